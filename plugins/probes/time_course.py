"""Probe ``time-course`` (Figs. 7, 8, 30, 31): hidden activity over trajectory time.

On ``n`` of the run's evaluation problems, recorded through the ordinary rollout:

- **Onset-aligned** (``mean_onset``, per layer): the mean activity at each step from target
  onset (step 0 = the response to the start posture; the ``settle`` steps before it are
  negative), ``span`` steps after onset.
- **End-aligned** (``mean_end``, per layer): the row at step s ≤ 0 holds the mean activity
  |s| steps before each trial's final movement step (step 0 = the final movement step,
  the response that made the last move; step −k = k steps earlier), ``span`` steps. A
  trial shorter than that adds nothing before its own onset. The figure's right panel
  and the recording's ``end`` timeline are these same rows.
- **Last danger** (condition ``last danger``): per trial its last near-collision posture
  (the last posture with clearance below ``danger``), the activity in up to ``window``
  movement steps before and after it (the responses to the postures before and after).
  Where the trajectory ends, or starts, within ``window`` steps of that posture, only the
  steps that exist are used, provided there are at least ``min_after`` after it and
  ``min_before`` before it; other trials are dropped and counted. Per unit ``before``,
  ``after``, ``change`` (after − before, the mean over trials of each trial's change) and
  ``sd_after`` (the within-trial sd of the after steps, over trials with two or more of
  them: how constant the activity then is); per layer ``before``, ``after``, ``change``
  and a bootstrap 95 % CI over trials (``change_lo`` / ``change_hi``).

What the numbers decide: a layer's ``change`` with a CI excluding 0 says its mean activity
moves when the danger of collision has passed (the dissertation's claim: feedforward h2
falls to a low constant, i.e. ``change`` < 0, a small ``after`` and a small ``sd_after``).
The verdict rests on ``change_trials`` trials (population rows): ``trials_with_danger``
had a danger posture at all, ``dropped_end`` of them lacked the declared minimum of steps
after it (``ends_in_danger`` of those end on a danger posture: their danger never passed,
so they say nothing either way) and ``dropped_start`` the minimum before it (the two add
up to the dropped trials); ``after_steps`` and ``before_steps`` are the mean steps per
kept trial (at most ``window``). A change resting on few trials, or on mostly short
windows, is weak evidence. The layer time courses also go to a rerun recording as
scalars (``time_course.rrd``).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from pydantic import Field, model_validator

from callosum.api import Component, ProbeConfig, ProbeContext, ProbeResult, RunShape, hookimpl
from callosum.framework.probes import pyplot

Series = dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
"""Per layer: (onset steps, onset means, end steps, end means), what rows, figure and recording show."""


class TimeCourseConfig(ProbeConfig):
    n: int = Field(200, ge=1, description="evaluation problems recorded")
    danger: float = Field(1 / 3, gt=0, description="near-collision: clearance below this (segment units)")
    window: int = Field(5, ge=1, description="steps before and after the last near-collision point (at most)")
    min_after: int = Field(
        2, ge=1, description="a trial counts only with at least this many movement steps after its last danger"
    )
    min_before: int = Field(
        2, ge=1, description="a trial counts only with at least this many movement steps before its last danger"
    )
    span: int = Field(40, ge=1, description="steps shown after onset and before the end")
    bootstrap: int = Field(500, ge=0, description="resamples of trials for the change's CI")
    figures: bool = True

    @model_validator(mode="after")
    def _minimum_within_window(self) -> "TimeCourseConfig":
        if max(self.min_after, self.min_before) > self.window:
            raise ValueError(f"min_after and min_before must not exceed window ({self.window})")
        return self


def end_steps(span: int) -> np.ndarray:
    """Steps of the end-aligned curve, −(span−1) … 0 (0 = the final movement step)."""
    return np.arange(-(span - 1), 1)


def end_aligned(act: np.ndarray, onset: int, end: np.ndarray, span: int) -> np.ndarray:
    """(trial, span, unit): column j holds each trial's activity at step ``end_steps[j]``
    from its end (``end``: one past its last valid time index); NaN before its onset."""
    at = end[:, None] - 1 + end_steps(span)[None]
    out = np.take_along_axis(act, np.clip(at, 0, act.shape[1] - 1)[..., None], 1)
    out[at < onset] = np.nan  # before onset: not movement
    return out


def scalars(series: Series) -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    """The recording's scalars: (entity path, steps, values) per layer and alignment."""
    for layer, (rel, on, rel_end, off) in series.items():
        for name, t, v in (("onset", rel, on), ("end", rel_end, off)):
            keep = np.isfinite(v)
            yield f"probes/time_course/{layer}/{name}", t[keep], v[keep]


class TimeCourse:
    def __init__(self, config: TimeCourseConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        return None

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg = self.config
        rec = ctx.collect(ctx.problems(cfg.n))
        rows, units = ctx.rows(), ctx.units
        act = rec.activity.astype(float)  # (trial, time, unit)
        steps = np.maximum(rec.lengths - 1, 1)  # movement steps with activity
        ended = end_aligned(act, rec.onset, rec.onset + steps, cfg.span)
        rel_end = end_steps(cfg.span)
        onset_axis = act[:, : rec.onset + cfg.span]
        series: Series = {}
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # empty time bins are expected
            for layer in dict.fromkeys(units.layer):
                cols = units.layer == layer
                on = np.nanmean(onset_axis[..., cols], axis=(0, 2))
                off = np.nanmean(ended[..., cols], axis=(0, 2))
                rel = np.arange(on.shape[0]) - rec.onset
                rows.population("mean_onset", on, "onset", rel, layer=layer)
                rows.population("mean_end", off, "end", rel_end, layer=layer)
                series[layer] = (rel, on, rel_end, off)
            self._danger(ctx, rows, rec, act, steps)
        artifacts = [self._recording(ctx, series)]
        if cfg.figures:
            artifacts.append(self._figure(ctx, series))
        return ProbeResult(rows, artifacts)

    def _danger(self, ctx: ProbeContext, rows, rec, act: np.ndarray, steps: np.ndarray) -> None:
        """Activity before vs after each trial's last near-collision posture, over the
        steps that exist on each side (up to ``window``, at least ``min_before`` / ``min_after``)."""
        cfg, units = self.config, ctx.units
        width = rec.postures.shape[1]
        valid = np.arange(width)[None] < rec.lengths[:, None]
        clearance = np.where(valid, ctx.body.clearance(np.nan_to_num(rec.postures, nan=90.0)), np.inf)
        near = clearance < cfg.danger
        has = near.any(1)
        last = np.where(has, width - 1 - np.argmax(near[:, ::-1], axis=1), -1)
        # posture t's response is movement step t, valid for t ≤ steps − 1
        n_before = np.minimum(cfg.window, np.maximum(last, 0))
        n_after = np.clip(steps - 1 - last, 0, cfg.window)
        short_start = has & (n_before < cfg.min_before)
        short_end = has & (n_after < cfg.min_after)
        ok = has & ~short_start & ~short_end
        rows.population("trials_with_danger", has.sum())
        rows.population("change_trials", ok.sum())
        rows.population("dropped_end", short_end.sum())
        rows.population("dropped_start", (short_start & ~short_end).sum())
        rows.population("ends_in_danger", (has & (last == rec.lengths - 1)).sum())
        if not ok.any():
            return
        rows.population("before_steps", n_before[ok].mean())
        rows.population("after_steps", n_after[ok].mean())
        offsets = np.arange(1, cfg.window + 1)
        before_all = self._around(act[ok], rec.onset, last[ok][:, None] - offsets, n_before[ok])
        after_all = self._around(act[ok], rec.onset, last[ok][:, None] + offsets, n_after[ok])
        before, after = np.nanmean(before_all, 1), np.nanmean(after_all, 1)  # (trial, unit)
        change = after - before
        spread = np.nanstd(after_all[n_after[ok] >= 2], 1)  # a lone step has no spread
        rows.per_unit("before", before.mean(0), "last danger")
        rows.per_unit("after", after.mean(0), "last danger")
        rows.per_unit("change", change.mean(0), "last danger")
        rows.per_unit("sd_after", spread.mean(0) if len(spread) else np.full(len(units), np.nan), "last danger")
        for layer in dict.fromkeys(units.layer):
            cols = units.layer == layer
            per_trial = change[:, cols].mean(1)
            rows.population("change", per_trial.mean(), "last danger", layer=layer)
            rows.population("before", before[:, cols].mean(), "last danger", layer=layer)
            rows.population("after", after[:, cols].mean(), "last danger", layer=layer)
            if cfg.bootstrap:
                draws = ctx.rng.integers(0, len(per_trial), size=(cfg.bootstrap, len(per_trial)))
                lo, hi = np.percentile(per_trial[draws].mean(1), [2.5, 97.5])
                rows.population("change_lo", lo, "last danger", layer=layer)
                rows.population("change_hi", hi, "last danger", layer=layer)

    @staticmethod
    def _around(act: np.ndarray, onset: int, at: np.ndarray, count: np.ndarray) -> np.ndarray:
        """(trial, window, unit) activity at movement steps ``at``; NaN beyond each trial's
        first ``count`` of them (the steps that do not exist)."""
        out = np.take_along_axis(act, np.clip(onset + at, 0, act.shape[1] - 1)[..., None], 1)
        out[np.arange(at.shape[1])[None] >= count[:, None]] = np.nan
        return out

    def _recording(self, ctx: ProbeContext, series: Series) -> tuple[str, Path]:
        """Layer means as rerun scalars on a ``step`` timeline (onset-aligned and end-aligned)."""
        import rerun as rr

        from callosum.framework.store.atomic import atomic_path

        path = ctx.path("time_course.rrd")
        with atomic_path(path) as tmp:
            rec = rr.RecordingStream("callosum")
            rec.save(str(tmp))
            for entity, t, v in scalars(series):
                rec.send_columns(
                    entity,
                    indexes=[rr.TimeColumn("step", sequence=t)],
                    columns=rr.Scalars.columns(scalars=v),
                )
            rec.flush()
            rec.disconnect()
        return "time_course_rrd", path

    def _figure(self, ctx: ProbeContext, series: Series) -> tuple[str, Path]:
        plt = pyplot()
        fig, (a, b) = plt.subplots(1, 2, figsize=(8, 3), sharey=True)
        for layer, (rel, on, rel_end, off) in series.items():
            a.plot(rel, on, label=layer)
            b.plot(rel_end, off, label=layer)
        a.axvline(0, color="0.6", lw=0.8)
        a.set_xlabel("steps from target onset")
        b.set_xlabel("steps from the end (0 = final step)")
        a.set_ylabel("mean activity")
        a.legend(fontsize=7)
        return ctx.figure(fig, "time_course")


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "time-course",
            TimeCourse,
            TimeCourseConfig,
            "Layer activity over time (onset- and end-aligned); change after the last collision danger.",
        )
    ]

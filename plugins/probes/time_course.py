"""Probe ``time-course`` (Figs. 7, 8, 30, 31): hidden activity over trajectory time.

On ``n`` of the run's evaluation problems: each layer's mean activity per time step
aligned to target onset (steps −settle … , the settle period first) and to the end of
the movement; per unit, its activity in the ``window`` steps before and after the
trajectory's last near-collision point (the last posture with clearance below
``danger``), which tests the claim that feedforward hidden layer 2 falls to a low
constant once the danger of collision has passed: ``change`` (after − before, with a
bootstrap CI over trials per layer) and ``sd_after`` (how constant it then is). The
layer time courses also go to a rerun recording as scalars (``time_course.rrd``).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from pydantic import Field

from callosum.framework import hookimpl
from callosum.framework.components import Component, ComponentConfig
from callosum.framework.probes import ProbeContext, ProbeResult, RunShape, pyplot


class TimeCourseConfig(ComponentConfig):
    n: int = Field(200, ge=1, description="evaluation problems recorded")
    danger: float = Field(1 / 3, gt=0, description="near-collision: clearance below this (segment units)")
    window: int = Field(5, ge=1, description="steps before and after the last near-collision point")
    span: int = Field(40, ge=1, description="steps shown after onset and before the end")
    bootstrap: int = Field(500, ge=0, description="resamples of trials for the change's CI")
    figures: bool = True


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
        width = act.shape[1]
        steps = np.maximum(rec.lengths - 1, 1)  # movement steps with activity
        end = rec.onset + steps  # one past each trial's last valid time index
        lag = np.arange(cfg.span)
        from_end = np.clip(end[:, None] - 1 - lag[None, ::-1], 0, width - 1)
        ended = np.take_along_axis(act, from_end[..., None], 1)
        ended[(end[:, None] - 1 - lag[None, ::-1]) < rec.onset] = np.nan  # before onset: not movement
        onset_axis = act[:, : rec.onset + cfg.span]
        layers = list(dict.fromkeys(units.layer))
        series = {}
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # empty time bins are expected
            for layer in layers:
                cols = units.layer == layer
                on = np.nanmean(onset_axis[..., cols], axis=(0, 2))
                off = np.nanmean(ended[..., cols], axis=(0, 2))
                rel = np.arange(on.shape[0]) - rec.onset
                rows.population("mean_onset", on, "onset", rel, layer=layer)
                rows.population("mean_end", off, "end", lag[::-1] - (cfg.span - 1), layer=layer)
                series[layer] = (rel, on, lag[::-1] - (cfg.span - 1), off)
            self._danger(ctx, rows, rec, act, steps)
        artifacts = [self._recording(ctx, series)]
        if cfg.figures:
            artifacts.append(self._figure(ctx, series))
        return ProbeResult(rows, artifacts)

    def _danger(self, ctx: ProbeContext, rows, rec, act: np.ndarray, steps: np.ndarray) -> None:
        """Activity before vs after each trial's last near-collision posture."""
        cfg, units = self.config, ctx.units
        width = rec.postures.shape[1]
        valid = np.arange(width)[None] < rec.lengths[:, None]
        clearance = np.where(valid, ctx.body.clearance(np.nan_to_num(rec.postures, nan=90.0)), np.inf)
        near = clearance < cfg.danger
        last = np.where(near.any(1), width - 1 - np.argmax(near[:, ::-1], axis=1), -1)
        ok = (last >= cfg.window) & (last + cfg.window < steps)
        rows.population("trials_with_danger", ok.sum())
        if not ok.any():
            return
        t = rec.onset + last[ok][:, None]
        before = np.take_along_axis(act[ok], (t - 1 - np.arange(cfg.window))[..., None], 1).mean(1)
        after_idx = t + 1 + np.arange(cfg.window)
        after_all = np.take_along_axis(act[ok], after_idx[..., None], 1)
        after = after_all.mean(1)
        change = after - before  # (trial, unit)
        rows.per_unit("before", before.mean(0), "last danger")
        rows.per_unit("after", after.mean(0), "last danger")
        rows.per_unit("change", change.mean(0), "last danger")
        rows.per_unit("sd_after", after_all.std(1).mean(0), "last danger")
        for layer in dict.fromkeys(units.layer):
            per_trial = change[:, units.layer == layer].mean(1)
            rows.population("change", per_trial.mean(), "last danger", layer=layer)
            rows.population("after", after[:, units.layer == layer].mean(), "last danger", layer=layer)
            if cfg.bootstrap:
                draws = ctx.rng.integers(0, len(per_trial), size=(cfg.bootstrap, len(per_trial)))
                lo, hi = np.percentile(per_trial[draws].mean(1), [2.5, 97.5])
                rows.population("change_lo", lo, "last danger", layer=layer)
                rows.population("change_hi", hi, "last danger", layer=layer)

    def _recording(self, ctx: ProbeContext, series: dict) -> tuple[str, Path]:
        """Layer means as rerun scalars on a ``step`` timeline (onset-aligned and end-aligned)."""
        import rerun as rr

        from callosum.framework.store.atomic import atomic_path

        path = ctx.path("time_course.rrd")
        with atomic_path(path) as tmp:
            rec = rr.RecordingStream("callosum")
            rec.save(str(tmp))
            for layer, (rel, on, rel_end, off) in series.items():
                for name, t, v in (("onset", rel, on), ("end", rel_end, off)):
                    keep = np.isfinite(v)
                    rec.send_columns(
                        f"probes/time_course/{layer}/{name}",
                        indexes=[rr.TimeColumn("step", sequence=t[keep])],
                        columns=rr.Scalars.columns(scalars=v[keep]),
                    )
            rec.flush()
            rec.disconnect()
        return "time_course_rrd", path

    def _figure(self, ctx: ProbeContext, series: dict) -> tuple[str, Path]:
        plt = pyplot()
        fig, (a, b) = plt.subplots(1, 2, figsize=(8, 3), sharey=True)
        for layer, (rel, on, rel_end, off) in series.items():
            a.plot(rel, on, label=layer)
            b.plot(rel_end, off, label=layer)
        a.axvline(0, color="0.6", lw=0.8)
        a.set_xlabel("steps from target onset")
        b.set_xlabel("steps to the end")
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

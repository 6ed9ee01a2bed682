"""Probe ``receptive-field`` (Figs. 11, 20, 35, 36): somatotopic, visual and bimodal fields.

At ``postures`` start postures of the run's evaluation problems, each unit's initial
response (mean over the first ``initial`` steps after target onset) is recorded for
touch targets at ``arc`` arc positions along the body's touch surface s ∈ [0,
``arc_length``] (somatotopic field; a body with a touch surface only, a
:class:`~callosum.api.TouchBody`: ``unfit`` says so of any other) and for a visual target
on a ``grid`` × ``grid`` grid over each hand's workspace, every other effector without
target (visual fields, condition ``visual-<effector>``: ``visual-left`` /
``visual-right`` on the two-arm body).

What the test decides, per unit × posture × field: *significant* — the response depends
on where the target is: a permutation one-way ANOVA over target positions (trials
shuffled across positions) gives ``p`` < ``alpha`` **and** the field's ``depth`` (range
of its position means) is at least ``depth`` activity units. Fields and depths describe
the responses as recorded; the test is run on them plus the declared trial noise
``response_noise`` (sd in activity units, independent per unit and trial), the
variability it is decided against: start jitter (``jitter``° per joint) alone leaves a
unit that reads only the target code without any (a touch target's code does not move
with the posture), and input ``noise`` (optional) passes through the unit's own gain, so
neither could fail a shallow field. Bimodal: significant in both. The criteria are in the rows as
``declared`` (condition = the config field).

Somatotopic fields are described by their patches (runs of arc positions above half
the field's range) and whether they cover both arms (s < 3 and s > 4: the two-arm body's
surface). The coherence question as a number (a body of two effectors, both fields): the
correlation, over arc positions, between a unit's somatotopic field and its visual
response to a visual target at the same surface point for the hand that would touch it
(the second effector's hand on the first half of the surface, else the first's: the
right hand on the left arm, else the left).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal, cast

import numpy as np
from pydantic import Field

from callosum.api import (
    Component,
    ProbeConfig,
    ProbeContext,
    ProbeResult,
    Rows,
    RunShape,
    TouchBody,
    effector_names,
    hookimpl,
)
from callosum.framework.probes import unit_panels
from callosum.plugins.probes import stats, trials

if TYPE_CHECKING:
    from callosum.api import Body, Task

Kind = Literal["somatotopic", "visual"]


class ReceptiveFieldConfig(ProbeConfig):
    fields: tuple[Kind, ...] | None = Field(None, description="which fields (default: every kind the task has)")
    postures: int = Field(3, ge=1, description="start postures (from the run's evaluation problems)")
    arc: int = Field(57, ge=4, description="touch-target arc positions over [0, 7]")
    grid: int = Field(6, ge=2, description="visual targets per workspace axis")
    repeats: int = Field(3, ge=2, description="jittered copies of every trial")
    jitter: float = Field(1.0, ge=0, description="start-posture jitter, degrees per joint (sd)")
    noise: float = Field(0.0, ge=0, description="input noise on every step's input (sd, input units)")
    response_noise: float = Field(
        0.01, ge=0, description="trial noise the tests are decided against (sd, activity units, per unit and trial)"
    )
    initial: int = Field(5, ge=1, description="steps after onset in the response")
    shuffles: int = Field(200, ge=0)
    alpha: float = Field(0.05, gt=0, lt=1)
    depth: float = Field(0.02, ge=0, description="least modulation (range of position means) counted")
    figures: bool = True


def no_touch_surface(body: Body) -> str | None:
    """Why somatotopic fields cannot be read on ``body`` (it has no touch surface), or None."""
    if isinstance(body, TouchBody):
        return None
    name = getattr(body, "name", type(body).__name__)
    return f"somatotopic fields need a body with a touch surface; {name} has none"


def kinds_of(task: Task) -> tuple[str, ...]:
    return tuple(
        k
        for k, ok in (
            ("somatotopic", trials.states_touch_targets(task)),
            ("visual", "targets" in getattr(task, "problem_keys", ())),
        )
        if ok
    )


class ReceptiveField:
    def __init__(self, config: ReceptiveFieldConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        have = kinds_of(shape.task)
        want = self.config.fields or have
        missing = [k for k in want if k not in have] or ([] if want else ["somatotopic or visual"])
        if missing:
            return f"{missing[0]} fields need a task with such targets (this task has: {', '.join(have) or 'none'})"
        if "somatotopic" in want and shape.body is not None:
            return no_touch_surface(shape.body)
        return None

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg = self.config
        want = cfg.fields or kinds_of(ctx.task)
        if "somatotopic" in want and (reason := no_touch_surface(ctx.body)):
            raise ValueError(reason)
        names = effector_names(ctx.body)
        j, e = ctx.body.n_joints, len(names)
        start = np.asarray(ctx.problems(cfg.postures)["start"], dtype=float)
        p = len(start)
        touch = cast("TouchBody", ctx.body)  # the fields lie along the body's touch surface (arc positions)
        arc = np.linspace(0.0, touch.arc_length, cfg.arc) if "somatotopic" in want else np.zeros(0)
        blocks: dict[str, tuple[dict, int]] = {}  # condition → (problems, positions)
        grids: dict[str, np.ndarray] = {}  # visual condition → its target points
        jit = lambda k: trials.jittered(
            np.repeat(start, k, 0).reshape(p, k, j),
            cfg.repeats,
            cfg.jitter,  # noqa: E731
            ctx.rng,
        ).reshape(-1, j)
        per = lambda values: np.repeat(np.tile(values, (p,) + (1,) * (values.ndim - 1)), cfg.repeats, 0)  # noqa: E731
        if "somatotopic" in want:
            blocks["somatotopic"] = (trials.touch_problems(ctx.task, ctx.body, jit(cfg.arc), per(arc)), cfg.arc)
        if "visual" in want:
            for h, side in enumerate(names):
                pts = trials.grid_points(trials.hand_box(ctx.body, ctx.rng, h, 2.0, 98.0), cfg.grid)
                tgt = np.full((len(pts), e, 2), np.nan)
                tgt[:, h] = pts
                grids[f"visual-{side}"] = pts
                blocks[f"visual-{side}"] = (
                    trials.hand_problems(ctx.task, ctx.body, jit(len(pts)), per(tgt))[0],
                    len(pts),
                )
        coherence = len(want) == 2 and e == 2
        if coherence:  # visual targets on the surface points the touch targets name
            surface, _ = touch.surface_frame(np.repeat(ctx.body.forward(start), cfg.arc, 0), np.tile(arc, p))
            tgt = np.full((p * cfg.arc, e, 2), np.nan)
            right = np.tile(arc < touch.arc_length / 2, p)  # the left arm's surface is touched by the right hand
            tgt[right, 1], tgt[~right, 0] = surface[right], surface[~right]
            blocks["coherence"] = (
                trials.hand_problems(ctx.task, ctx.body, jit(cfg.arc), np.repeat(tgt, cfg.repeats, 0))[0],
                cfg.arc,
            )
        problems = trials.stack([b[0] for b in blocks.values()])
        labels = np.concatenate([np.full(len(b[0]["start"]), c) for c, b in blocks.items()])
        rec = ctx.collect(problems, steps=cfg.initial, condition=labels, noise=cfg.noise, rng=ctx.rng)
        resp = rec.window(0, cfg.initial)
        rows = ctx.rows()
        fields, sig = {}, {}
        for c, (_, k) in blocks.items():
            y = resp[labels == c].reshape(p, k, cfg.repeats, -1).transpose(3, 0, 1, 2)  # (unit, posture, k, rep)
            fields[c] = y.mean(-1)
            if c == "coherence":
                continue
            noisy = stats.recorded(y.reshape(*y.shape[:2], -1), cfg.response_noise, ctx.rng)
            f, pval = stats.anova_pvalue(noisy, np.repeat(np.arange(k), cfg.repeats), k, ctx.rng, cfg.shuffles)
            depth = fields[c].max(-1) - fields[c].min(-1)
            sig[c] = (pval < cfg.alpha) & (depth >= cfg.depth)
            for name, v in (("p", pval), ("depth", depth), ("significant", sig[c].astype(float))):
                rows.per_unit(name, v, c, np.arange(p))
            for i in range(p):
                rows.per_unit("field", fields[c][:, i], f"{c} posture {i}", np.arange(k))
            rows.population("significant_fraction", sig[c].mean(), c)
        if "somatotopic" in fields:
            self._somatotopic(rows, fields["somatotopic"], sig["somatotopic"], arc)
        if len(want) == 2:
            self._bimodal(rows, fields, sig, names)
        for name in ("alpha", "depth", "response_noise", "noise"):
            rows.population("declared", getattr(cfg, name), name)
        artifacts = []
        if cfg.figures and "somatotopic" in fields:
            artifacts.append(self._somatotopic_figure(ctx, fields["somatotopic"], arc))
        if cfg.figures:
            artifacts += [self._visual_figure(ctx, c, pts, fields[c][:, 0]) for c, pts in grids.items()]
        return ProbeResult(rows, artifacts)

    def _somatotopic(self, rows: Rows, field: np.ndarray, sig: np.ndarray, arc: np.ndarray) -> None:
        lo, hi = field.min(-1, keepdims=True), field.max(-1, keepdims=True)
        above = (field - lo) > 0.5 * (hi - lo)
        patches = above[..., 0] + (above[..., 1:] & ~above[..., :-1]).sum(-1)
        bilateral = above[..., arc < 3.0].any(-1) & above[..., arc > 4.0].any(-1)
        steps = np.arange(field.shape[1])
        rows.per_unit("patches", patches, "somatotopic", steps)
        rows.per_unit("bilateral", bilateral.astype(float), "somatotopic", steps)
        rows.population("bilateral_fraction", bilateral[sig].mean() if sig.any() else np.nan, "somatotopic")
        rows.population("mean_patches", patches[sig].mean() if sig.any() else np.nan, "somatotopic")

    def _bimodal(
        self, rows: Rows, fields: dict[str, np.ndarray], sig: dict[str, np.ndarray], names: tuple[str, ...]
    ) -> None:
        """Bimodal units (a significant touch field and a visual one of any hand); their
        coherence where it was measured (two effectors)."""
        bimodal = sig["somatotopic"] & np.any([sig[f"visual-{side}"] for side in names], axis=0)
        steps = np.arange(bimodal.shape[1])
        rows.per_unit("bimodal", bimodal.astype(float), "bimodal", steps)
        r = None
        if "coherence" in fields:
            a, b = fields["somatotopic"], fields["coherence"]
            a, b = a - a.mean(-1, keepdims=True), b - b.mean(-1, keepdims=True)
            with np.errstate(invalid="ignore", divide="ignore"):
                r = (a * b).sum(-1) / np.sqrt((a * a).sum(-1) * (b * b).sum(-1))
            rows.per_unit("coherence", r, "bimodal", steps)
        rows.population("bimodal_fraction", bimodal.mean(), "bimodal")
        if r is not None:
            rows.population("mean_coherence", np.nanmean(r[bimodal]) if bimodal.any() else np.nan, "bimodal")
            rows.population("coherent_fraction", (r[bimodal] > 0.5).mean() if bimodal.any() else np.nan, "bimodal")

    def _somatotopic_figure(self, ctx: ProbeContext, field: np.ndarray, arc: np.ndarray) -> tuple:
        fig, panels = unit_panels(ctx.units.names(), (1.6, 1.2), sharex=True)
        for u, ax in enumerate(panels):
            ax.plot(arc, field[u].T, lw=0.8)
            ax.tick_params(labelsize=5)
        fig.suptitle("somatotopic fields (activity vs arc position s, one line per posture)", fontsize=8)
        return ctx.figure(fig, "somatotopic_fields")

    def _visual_figure(self, ctx: ProbeContext, condition: str, points: np.ndarray, field: np.ndarray) -> tuple:
        """Each unit's visual field (activity vs target location) at the first posture."""
        g = self.config.grid
        fig, panels = unit_panels(ctx.units.names(), (1.5, 1.5))
        extent = (points[:, 0].min(), points[:, 0].max(), points[:, 1].min(), points[:, 1].max())
        for u, ax in enumerate(panels):
            ax.set_axis_off()
            ax.imshow(field[u].reshape(g, g), origin="lower", extent=extent, vmin=0, vmax=1, cmap="viridis")
        fig.suptitle(f"visual fields, {condition.removeprefix('visual-')} hand's target, posture 0", fontsize=8)
        return ctx.figure(fig, f"visual_fields_{condition.removeprefix('visual-')}")


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "receptive-field",
            ReceptiveField,
            ReceptiveFieldConfig,
            "Somatotopic, visual and bimodal fields; coherence of visual and touch fields (Figs. 11, 20, 35, 36).",
        )
    ]

"""Probe ``motornet-tuning``: preferred directions on centre-out reaching, and each hand's
reach, intact or with blocks cut.

From the centre posture of the run's ``motornet-centre-out`` task, ``directions`` targets
``distance`` away (evenly spaced from 0°, rightward) are reached under each cue: for one
arm, that arm (``arm``); for two, each hand alone while the other holds (``left``,
``right``) and both together toward the same direction (``both``). Each movement is
driven for ``steps`` network steps through MotorNet's integration (the network's own
movement, no early stop), and every hidden unit's mean activity over the first
``window`` steps is fitted, per cue, by the classic cosine tuning curve
a(θ) = b0 + b1 cos θ + b2 sin θ (least squares): its preferred direction
atan2(b2, b1), its depth hypot(b1, b2) and R².

Rows per unit and cue: ``pd`` (degrees, 0–360), ``depth``, ``r2`` (NaN for a unit whose
activity does not vary). Population rows per cue: ``units``; ``tuned`` (the fraction with
R² ≥ ``r2_tuned`` and depth ≥ ``min_depth``); ``r2_median``; of the tuned units,
``pd_resultant`` (the mean resultant length of their PDs: 0 for PDs spread evenly round
the circle, 1 for one shared direction), ``pd_bimodal`` and ``pd_axis`` (the same of the
doubled angles, and its axis in degrees, 0–180: PDs clustered at two opposite
directions, the bimodal distribution of muscle-driven arms, show here and not in
``pd_resultant``), ``pd_max_gap`` (the widest arc, degrees, with
no PD in it: 360/n for n evenly spread) and ``pd_octant`` (the count whose PD falls in
each 45° octant from 0°, step k = octant k); per hand (``side`` names it), a cued hand's
``reached`` (the fraction of movements that came within the task's radius of the
target), a holding hand's ``held`` (the fraction that stayed within the radius of its
start all along), and either's ``final_error`` (its distance from that point at the last
step, m). ``lesion`` cuts blocks first (``"a->b+c->d"`` joins them), to
see what a cut commissure does to each hand's reach and tuning.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch
from pydantic import Field

from callosum.api import ProbeConfig, ProbeContext, ProbeResult, RunShape
from callosum_motornet.arms import MuscleArms
from callosum_motornet.reach import CentreOut


class TuningConfig(ProbeConfig):
    directions: int = Field(16, ge=3, description="reach directions, evenly spaced from 0°")
    distance: float | None = Field(None, gt=0, description="target distance, m (None: the task's)")
    steps: int = Field(100, ge=1, description="network steps each movement is driven")
    window: int = Field(30, ge=1, description="steps after the target shows whose mean activity is fitted")
    r2_tuned: float = Field(0.7, ge=0, le=1, description="R² at or above which a unit counts as tuned")
    min_depth: float = Field(1e-3, ge=0, description="tuning depth below which a unit counts as untuned")
    lesion: tuple[str, ...] = Field((), description="blocks cut before probing ('a->b+c->d': several at once)")


def cosine_fit(theta: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares b0 + b1 cos θ + b2 sin θ per unit: activity a (directions, units) at
    θ (directions,) radians → (pd degrees in [0, 360), depth, R²; NaN where a is constant)."""
    design = np.stack([np.ones_like(theta), np.cos(theta), np.sin(theta)], axis=1)
    coef, *_ = np.linalg.lstsq(design, a, rcond=None)
    residual = ((a - design @ coef) ** 2).sum(axis=0)
    total = ((a - a.mean(axis=0)) ** 2).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        r2 = np.where(total > 1e-12 * np.maximum(1.0, (a**2).sum(axis=0)), 1.0 - residual / total, np.nan)
    return np.rad2deg(np.arctan2(coef[2], coef[1])) % 360.0, np.hypot(coef[1], coef[2]), r2


def spread(pd: np.ndarray) -> dict[str, Any]:
    """Of preferred directions (degrees): ``resultant``, their mean resultant length;
    ``bimodal``, that of the doubled angles (near 1 for PDs clustered at two opposite
    directions, an axis, as well as for one direction), and ``axis``, that axis (degrees,
    0–180); ``gap``, the widest empty arc (degrees; NaN for none); ``octants``, the count
    per 45° octant."""
    octants = np.bincount((np.asarray(pd) // 45.0).astype(int) % 8, minlength=8)
    if not len(pd):
        return {"resultant": np.nan, "bimodal": np.nan, "axis": np.nan, "gap": np.nan, "octants": octants}
    rad = np.deg2rad(pd)
    ordered = np.sort(pd)
    gaps = np.diff(np.concatenate([ordered, ordered[:1] + 360.0]))
    c2, s2 = np.cos(2 * rad).mean(), np.sin(2 * rad).mean()
    return {
        "resultant": float(np.hypot(np.cos(rad).mean(), np.sin(rad).mean())),
        "bimodal": float(np.hypot(c2, s2)),
        "axis": float(np.rad2deg(np.arctan2(s2, c2)) / 2 % 180.0),
        "gap": float(gaps.max()),
        "octants": octants,
    }


def cues(body: MuscleArms) -> dict[str, np.ndarray]:
    """The hands cued (k,) per cue: the one arm; or each hand alone and both together."""
    if body.k == 1:
        return {body.arm_names[0]: np.ones(1, dtype=bool)}
    alone = {name: np.eye(body.k, dtype=bool)[a] for a, name in enumerate(body.arm_names)}
    return alone | {"both": np.ones(body.k, dtype=bool)}


def movement_targets(
    body: MuscleArms, task: CentreOut, mask: np.ndarray, directions: int, distance: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Centre-out problems, one per row of ``mask`` (problems, k): the start postures (the
    centre) and the targets (problems, k, 2): problem p's cued hands aim ``distance`` (None:
    the task's) in direction (p mod directions) · 360°/directions, the others hold."""
    n = len(mask)
    start = np.tile(np.tile([task.config.shoulder, task.config.elbow], body.k), (n, 1))
    theta = 2 * np.pi * (np.arange(n) % directions) / directions
    hands = body.forward(start)[:, [e.tip for e in body.effectors]]
    offset = (distance or task.config.distance) * np.stack([np.cos(theta), np.sin(theta)], -1)[:, None]
    return start, np.where(np.asarray(mask)[:, :, None], hands + offset, hands)


class Tuning:
    def __init__(self, config: TuningConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        if not isinstance(shape.task, CentreOut) or not isinstance(shape.body, MuscleArms):
            return "it reaches centre-out with a MotorNet body: the task must be motornet-centre-out"
        blocks = set(getattr(shape.network, "blocks", {}))
        unknown = [b for target in self.config.lesion for b in target.split("+") if b not in blocks]
        return f"the network has no block {unknown[0]!r}" if unknown else None

    def movements(self, model: Any, body: MuscleArms, task: CentreOut, mask: np.ndarray) -> dict[str, np.ndarray]:
        """Every direction reached with the hands of ``mask`` cued: hidden activity (steps,
        directions, units) and each hand's distance from its aim at every step."""
        c, n = self.config, self.config.directions
        theta = 2 * np.pi * np.arange(n) / n
        start, targets = movement_targets(body, task, np.tile(mask, (n, 1)), n, c.distance)
        state, aim = body.initial_state(start), torch.as_tensor(targets, dtype=torch.float32)
        h, acts, dist = model.initial_state(n), [], []
        with torch.no_grad():
            for _ in range(c.steps):
                out, h, layers = model.step(task.observe(body, state, aim), h)
                acts.append(torch.cat(list(layers.values()), dim=-1).numpy())
                state = body.step_state(state, out.numpy())
                dist.append(torch.linalg.vector_norm(body.hand_tensor(state) - aim, dim=-1).numpy())
        return {"activity": np.stack(acts), "distance": np.stack(dist), "theta": theta}

    def run(self, ctx: ProbeContext) -> ProbeResult:
        c, body, task = self.config, ctx.body, ctx.task
        assert isinstance(body, MuscleArms) and isinstance(task, CentreOut)  # unfit says so
        model = ctx.model
        if c.lesion:
            model = copy.deepcopy(model)
            for target in c.lesion:
                for block in target.split("+"):
                    model.lesion(block)
        rows = ctx.rows()
        for cue, mask in cues(body).items():
            moved = self.movements(model, body, task, mask)
            mean = moved["activity"][: c.window].mean(axis=0)  # (directions, units)
            pd, depth, r2 = cosine_fit(moved["theta"], mean)
            for name, values in (("pd", pd), ("depth", depth), ("r2", r2)):
                rows.per_unit(name, values, condition=cue)
            tuned = (np.nan_to_num(r2, nan=0.0) >= c.r2_tuned) & (depth >= c.min_depth)
            pds = spread(pd[tuned])
            rows.population("units", len(pd), condition=cue)
            rows.population("tuned", float(tuned.mean()), condition=cue)
            rows.population("r2_median", float(np.nanmedian(r2)) if np.isfinite(r2).any() else np.nan, condition=cue)
            rows.population("pd_resultant", pds["resultant"], condition=cue)
            rows.population("pd_bimodal", pds["bimodal"], condition=cue)
            rows.population("pd_axis", pds["axis"], condition=cue)
            rows.population("pd_max_gap", pds["gap"], condition=cue)
            rows.population("pd_octant", pds["octants"], condition=cue, step=np.arange(8))
            for a, hand in enumerate(body.arm_names):
                near = moved["distance"][:, :, a] <= task.config.radius  # (steps, directions)
                if mask[a]:  # a cued hand reaches when it comes within the radius
                    rows.population("reached", float(near.any(axis=0).mean()), condition=cue, side=hand)
                else:  # a hand that holds must stay within it all along
                    rows.population("held", float(near.all(axis=0).mean()), condition=cue, side=hand)
                final = float(moved["distance"][-1, :, a].mean())
                rows.population("final_error", final, condition=cue, side=hand)
        return ProbeResult(rows)

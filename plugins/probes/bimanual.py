"""Probe ``bimanual`` (Donchin et al. 1998; Figs. 32–33): is a unit's bilateral response
a weighted sum of its unilateral ones?

A body of two effectors only (``unfit`` says so of any other). Conditions, weights and
classes are named by its effectors, ``a`` and ``b`` below (``left`` and ``right`` on the
two-arm body, whose names the examples use). From the grid starts of
``preferred-direction``, the left hand alone moves in each of the directions, the right
hand alone, and both together in every pair of those directions (so each bilateral
movement is made of two unilateral ones). Per unit: the regression of its bilateral
responses on the two unilateral responses (``w_a``, ``w_b``: w_left, w_right; R²), and
its class by whether its response depends on the movement in each condition:
``a-only`` (``left-only``), ``b-only``, ``both``, ``exclusively-bilateral`` (only when
both move) or ``none``; counts per layer and side.

What the test decides, per unit and condition (``left``, ``right``, ``bilateral``):
*modulated* — the response depends on the movement: one permutation test of the one-way
ANOVA over directions (or direction pairs), F summed over starts with trials shuffled
within each start, gives ``p`` < ``alpha`` **and** the modulation ``depth`` (the largest
range of direction means at any start) is at least ``depth`` activity units. Depth and
weights describe the responses as recorded; the test is run on them plus the declared
trial noise ``response_noise`` (as in ``preferred-direction``), so that it can fail. The
weights are guarded: a hand whose unilateral depth is below ``min_range`` is left out of
the regression and its weight is NaN (undefined: a flat regressor's weight only fits
jitter); with both out, the fit is the intercept alone (R² 0). ``weights_undefined``
counts those units per weight; the criteria are in the rows as ``declared`` (condition =
the config field).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
from pydantic import Field

from callosum.api import Component, ProbeContext, ProbeResult, RunShape, effector_names, hookimpl
from callosum.plugins.probes import stats
from callosum.plugins.probes.preferred_direction import (
    DirectionTrialsConfig,
    direction_battery,
    grid_starts,
    hand_target_unfit,
    responses,
)

CLASSES = ("none", "left-only", "right-only", "both", "exclusively-bilateral")
"""The classes on the two-arm body (:func:`classes` of its effectors)."""


def classes(names: Sequence[str]) -> tuple[str, ...]:
    """The unit classes on a body whose two effectors are ``names``, by class index."""
    a, b = names
    return ("none", f"{a}-only", f"{b}-only", "both", "exclusively-bilateral")


def two_effectors(names: Sequence[str]) -> str | None:
    """Why the bimanual battery cannot run on a body of these effectors, or None."""
    if len(names) == 2:
        return None
    return f"bimanual needs a body with two effectors; this one has {len(names)} ({', '.join(names) or 'none'})"


class BimanualConfig(DirectionTrialsConfig):
    directions: int = Field(4, ge=2, description="directions per hand (bilateral trials: every pair)")
    repeats: int = Field(3, ge=2, description="jittered copies of every trial (the ANOVA's within-group spread)")
    min_range: float = Field(
        0.02, ge=0, description="w_left / w_right undefined (NaN) below this unilateral depth of that hand"
    )
    window: Literal["initial", "movement"] = "initial"


class Bimanual:
    def __init__(self, config: BimanualConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        reason = hand_target_unfit(shape)
        if reason or shape.body is None:
            return reason
        return two_effectors(effector_names(shape.body))

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg = self.config
        names = effector_names(ctx.body)
        reason = two_effectors(names)
        if reason:
            raise ValueError(reason)
        a, b = names
        labels_of = classes(names)
        d = cfg.directions
        theta = np.arange(d) * 360.0 / d
        start, _ = grid_starts(ctx, cfg)
        s = len(start)
        nan = np.full(d, np.nan)
        li, ri = np.meshgrid(np.arange(d), np.arange(d), indexing="ij")
        pairs = np.stack([theta[li.ravel()], theta[ri.ravel()]], -1)
        blocks = {
            a: (start, np.broadcast_to(np.stack([theta, nan], -1), (s, d, 2))),
            b: (start, np.broadcast_to(np.stack([nan, theta], -1), (s, d, 2))),
            "bilateral": (start, np.broadcast_to(pairs, (s, d * d, 2))),
        }
        problems, labels, kept = direction_battery(ctx, cfg, blocks)
        common = np.intersect1d(np.intersect1d(kept[a], kept[b]), kept["bilateral"])
        resp = responses(ctx, cfg, problems, labels)[cfg.window]
        units = resp.shape[1]
        y = {}
        for c, k in ((a, d), (b, d), ("bilateral", d * d)):
            r = resp[labels["condition"] == c].reshape(len(kept[c]), k, cfg.repeats, units)
            y[c] = r[np.searchsorted(kept[c], common)].transpose(3, 0, 1, 2)  # (unit, start, k, repeat)
        rows = ctx.rows()
        tests = {c: self._modulated(ctx, v, stats.recorded(v, cfg.response_noise, ctx.rng)) for c, v in y.items()}
        sig = {c: (p < cfg.alpha) & (depth >= cfg.depth) for c, (p, depth) in tests.items()}
        cls = np.select([sig[a] & sig[b], sig[a], sig[b], sig["bilateral"]], [3, 1, 2, 4], 0)
        for index, label in enumerate(labels_of):
            rows.per_unit("class", cls[cls == index], label, units=np.flatnonzero(cls == index))
        for c in y:
            rows.per_unit("modulated", sig[c].astype(float), c)
            rows.per_unit("p", tests[c][0], c)
            rows.per_unit("depth", tests[c][1], c)
        w = self._regression(y, names, tests[a][1] >= cfg.min_range, tests[b][1] >= cfg.min_range)
        model = f"bilateral ~ {a} + {b}"
        for name, values in w.items():
            rows.per_unit(name, values, model)
        rows.population("mean_r2", np.nanmean(w["r2"]) if np.isfinite(w["r2"]).any() else np.nan, model)
        for name in (f"w_{a}", f"w_{b}"):
            rows.population("weights_undefined", np.isnan(w[name]).sum(), name)
        layer, side = rows.units.layer, rows.units.side
        for lay in dict.fromkeys(layer):
            for sd in dict.fromkeys(side[layer == lay]):
                sel = (layer == lay) & (side == sd)
                for index, label in enumerate(labels_of):
                    rows.population("count", (cls[sel] == index).sum(), label, layer=lay, side=sd)
        rows.population("starts", len(common))
        for name in ("alpha", "depth", "min_range", "response_noise", "noise"):
            rows.population("declared", getattr(cfg, name), name)
        return ProbeResult(rows)

    def _modulated(self, ctx: ProbeContext, v: np.ndarray, noisy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per unit: the permutation p of the one-way ANOVA F of ``noisy`` summed over
        starts (trials shuffled within each start) and the depth of ``v``, the largest
        range of direction means at any start."""
        cfg = self.config
        units, starts, k, reps = v.shape
        groups = np.repeat(np.arange(k), reps)
        y = noisy.reshape(units, starts, k * reps)
        f = stats.anova_f(y, groups, k).sum(1)
        perms = stats.permutations(ctx.rng, cfg.shuffles, k * reps)
        null = stats.shuffled(lambda z: stats.anova_f(z, groups, k), y, perms).sum(1)
        means = v.mean(-1)
        return stats.perm_pvalue(f, null), (means.max(-1) - means.min(-1)).max(1)

    def _regression(
        self, y: dict[str, np.ndarray], names: Sequence[str], use_left: np.ndarray, use_right: np.ndarray
    ) -> dict[str, np.ndarray]:
        """bilateral(i, j) = w0 + w_a·a(i) + w_b·b(j) per unit over starts and direction
        pairs (means over repeats; a, b = ``names``, w_left and w_right on the two-arm
        body); one 3 × 3 solve per unit, all at once. A hand not in use (per unit) is
        left out of its unit's regression: weight NaN."""
        a, b = names
        d = y[a].shape[2]
        left = np.repeat(y[a].mean(-1), d, axis=2)  # pair (i, j) → first hand's i
        right = np.tile(y[b].mean(-1), (1, 1, d))  # pair (i, j) → second hand's j
        bil = y["bilateral"].mean(-1)
        units = bil.shape[0]
        x = np.stack([np.ones_like(left), left, right], -1).reshape(units, -1, 3)
        x = x * np.stack([np.ones(units), use_left, use_right], -1)[:, None, :]  # a zero column: weight 0
        t = bil.reshape(units, -1)
        gram = x.transpose(0, 2, 1) @ x + 1e-9 * np.eye(3)
        coef = np.linalg.solve(gram, (x.transpose(0, 2, 1) @ t[..., None]))[..., 0]
        resid = t - (x @ coef[..., None])[..., 0]
        total = ((t - t.mean(1, keepdims=True)) ** 2).sum(1)
        with np.errstate(invalid="ignore", divide="ignore"):
            r2 = np.where(total > 1e-20, 1 - (resid**2).sum(1) / total, np.nan)
        return {
            "w0": coef[:, 0],
            f"w_{a}": np.where(use_left, coef[:, 1], np.nan),
            f"w_{b}": np.where(use_right, coef[:, 2], np.nan),
            "r2": r2,
        }


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "bimanual",
            Bimanual,
            BimanualConfig,
            "Bilateral responses regressed on unilateral ones; left/right/both/exclusively-bilateral "
            "classes (Figs. 32–33).",
        )
    ]

"""Probe ``lesion`` (graded; the question §4.6 leaves open): graceful, threshold or
specific failure?

Each target — a named connection block (or several joined by ``+``, cut together: one
lesion order over all their weights), or a named set of units (``layer:index``, listed
or ``selected`` from another probe's results on the run, e.g. the units bimanual classed
exclusively bilateral) — is lesioned at every fraction (a block: that fraction of its
weights zeroed; a unit set: that fraction of its units silenced, i.e. every weight
carrying their activity out zeroed; ``cut`` says what a cut pathway then carries:
nothing, or its source units' resting or mean activity, :mod:`callosum.plugins.probes.cuts`),
and each lesioned network is scored exactly as the
run scored its own: on the first ``n`` of the run's own evaluation problems
(``ProbeContext.problems``; at most ``evaluation.n``, so with ``n ≥ evaluation.n`` the
intact point *is* the run's stored score), with the run's per-task step budget
(``ProbeContext.budget``), its settle steps, and chained as the run was when it set
``evaluation.chain``.

Lesions are nested: in each of ``draws`` draws one random order of the target's weights
(or units) is drawn, and fraction f cuts the first ``round(f·N)`` of it, so within a
draw a larger fraction's lesion contains every smaller one's. The curve is the mean of
the draws' nested curves. A fraction that cuts nothing (0) is the intact network and one
that cuts everything (1) is the same for every draw: each is scored once.

Intervals: every rate's ``_lo``/``_hi`` (and each mean step's) is a ``level`` percentile
bootstrap interval over both sources of variation, draws and problems: each of
``bootstrap`` replicates resamples the draws with replacement and, independently, the
problems with replacement — one problem resample shared by every draw, since every draw
is scored on the same problems (a crossed, "pigeonhole" bootstrap). So fractions 0 and 1
get the width of the problems' sampling, and interior fractions that of both.

Rows per target × fraction (step k = fraction k): ``fraction``, ``draws`` (distinct
lesions scored there), each outcome rate (``reached``, ``colliding`` …, ``thick_contact``)
with ``_lo``/``_hi`` (``folded``: every joint's total Δq negative, :func:`~callosum.plugins.probes.cuts.folded`),
``mean_step_theta<j>`` (Δq per step, degrees: the "arms fold" claim)
with ``_lo``/``_hi``; per target ``half_intact_fraction`` — the fraction at which mean
*reached* falls below half of intact (linear interpolation; NaN if it never does); per
unit set ``units`` (its size); and ``problems`` (how many were scored).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from pydantic import Field, field_validator

from callosum.api import (
    Component,
    ComponentConfig,
    ProbeConfig,
    OUTCOMES,
    ProbeContext,
    ProbeResult,
    RunShape,
    hookimpl,
)
from callosum.framework.probes import pyplot
from callosum.plugins.probes.cuts import Cut, blocks_of, cut_target, folded, layer_values, silence_units

if TYPE_CHECKING:
    from callosum.api import Network, Problems

RATES = (*OUTCOMES, "thick contact", "folded")


class UnitSelection(ComponentConfig):
    """Units another probe picked out on this run: those with a row of ``probe`` named
    ``name`` (at ``condition``, with ``value`` if given), e.g. bimanual's
    ``class`` at ``exclusively-bilateral``. That probe must have finished on the run."""

    probe: str
    name: str
    condition: str | None = None
    value: float | None = None


class LesionConfig(ProbeConfig):
    blocks: tuple[str, ...] = Field((), description="connection blocks to lesion, e.g. 'left->right'")
    units: dict[str, tuple[str, ...]] = Field(
        default_factory=dict, description="named unit sets, e.g. {bilateral = ['left:3', 'right:7']}"
    )
    selected: dict[str, UnitSelection] = Field(
        default_factory=dict, description="named unit sets chosen by an earlier probe's results"
    )
    fractions: tuple[float, ...] = Field((0.0, 0.25, 0.5, 0.75, 1.0), min_length=1)
    draws: int = Field(
        10, ge=1, description="random lesion orders (nested over fractions); one where the lesion is deterministic"
    )
    n: int = Field(500, ge=1, description="the first n of the run's own evaluation problems (at most evaluation.n)")
    bootstrap: int = Field(2000, ge=10, description="bootstrap replicates (draws and problems resampled)")
    level: float = Field(0.95, gt=0, lt=1, description="coverage of the percentile bootstrap intervals")
    cut: Cut = Field(
        "zero",
        description="what a cut pathway carries: 'zero' (weights zeroed), 'rest' or 'mean' (its source units' "
        "resting or mean activity, clamped)",
    )
    figures: bool = True

    @field_validator("fractions")
    @classmethod
    def _unit_interval(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(not 0.0 <= f <= 1.0 for f in v):
            raise ValueError("lesion fractions must lie in [0, 1]")
        return tuple(sorted(set(v)))


def unit_list(names: tuple[str, ...]) -> list[tuple[str, int]]:
    return [(n.rsplit(":", 1)[0], int(n.rsplit(":", 1)[1])) for n in names]


@dataclass(frozen=True)
class Scored:
    """One network scored on the probe's problems, problem by problem."""

    hits: np.ndarray  # (n, len(RATES)) 0/1: each problem's outcome (and thick contact)
    moved: np.ndarray  # (n, joints) each trajectory's total Δq, degrees
    steps: np.ndarray  # (n,) movement steps
    mean_step: np.ndarray  # (joints,) the run's own statistic: Σ moved / Σ steps


class Lesion:
    def __init__(self, config: LesionConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        cfg = self.config
        if not cfg.blocks and not cfg.units and not cfg.selected:
            return "give 'blocks', 'units' or 'selected' to lesion"
        named = [b for target in cfg.blocks for b in blocks_of(target)]
        missing = [b for b in named if b not in shape.network.blocks]
        if missing:
            return f"no block {missing[0]!r} (blocks: {', '.join(shape.network.blocks)})"
        if cfg.cut != "zero" and (inputs := [b for b in named if b.split("->")[0] == "input"]):
            return f"cut {cfg.cut!r} clamps a hidden layer's activity: block {inputs[0]!r} comes from the input"
        sizes = shape.network.sizes
        for set_name, names in cfg.units.items():
            for name in names:
                layer, _, index = name.rpartition(":")
                if layer not in sizes or not index.isdigit() or int(index) >= sizes[layer]:
                    return f"unit set {set_name!r}: no unit {name!r} (name units 'layer:index')"
        return None

    def _unit_sets(self, ctx: ProbeContext) -> dict[str, tuple[str, ...]]:
        """The explicit unit sets and those chosen from earlier probes' rows."""
        sets = dict(self.config.units)
        names = ctx.units.names()
        for set_name, sel in self.config.selected.items():
            rows = ctx.earlier(sel.probe)
            if rows.empty:
                raise ValueError(f"unit set {set_name!r}: probe {sel.probe!r} has no finished results on this run")
            keep = (rows["name"] == sel.name) & (rows["unit"] >= 0)
            if sel.condition is not None:
                keep &= rows["condition"] == sel.condition
            if sel.value is not None:
                keep &= rows["value"] == sel.value
            sets[set_name] = tuple(names[u] for u in sorted(set(rows[keep]["unit"])))
        return sets

    def _size(self, ctx: ProbeContext, target: str, sets: dict[str, tuple[str, ...]]) -> int:
        """How many weights (a block) or units (a set) the target's lesion orders permute."""
        if target in self.config.blocks:
            return sum(ctx.model.block(*b.split("->")).weight.numel() for b in blocks_of(target))
        return len(sets[target])

    def _lesioned(
        self,
        ctx: ProbeContext,
        target: str,
        fraction: float,
        order: torch.Tensor,
        sets: dict[str, tuple[str, ...]],
        values: dict[str, torch.Tensor] | None,
    ) -> Network:
        """A copy of the run's network with the first ``round(fraction·N)`` of ``order``
        cut (clamped to ``values`` unless None)."""
        model = copy.deepcopy(ctx.model)
        if target in self.config.blocks:
            cut_target(model, target, fraction, order, values)
        else:
            units = unit_list(sets[target])
            chosen = order[: round(fraction * len(units))]
            silence_units(model, [units[i] for i in chosen.tolist()], values)
        return model

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg = self.config
        n = min(cfg.n, ctx.spec.evaluation.n)
        problems, budget = ctx.problems(n), ctx.budget(n)
        gen = torch.Generator().manual_seed(int(ctx.rng.integers(2**31)))
        boot = np.random.default_rng(int(ctx.rng.integers(2**31)))
        rows, artifacts = ctx.rows(), []

        intact = scored(ctx, ctx.model, problems, budget)
        values = None if cfg.cut == "zero" else layer_values(ctx, problems, cfg.cut)
        m = len(intact.steps)  # the problems scored (whole chains only, when chained)
        rows.population("problems", m)
        # one resample of problems and of draws per replicate, shared by every target and
        # fraction (so curves and their intervals are comparable)
        w = boot.multinomial(m, np.full(m, 1 / m), size=cfg.bootstrap).astype(float)
        v = boot.multinomial(cfg.draws, np.full(cfg.draws, 1 / cfg.draws), size=cfg.bootstrap).astype(float)
        q = [(1 - cfg.level) / 2, (1 + cfg.level) / 2]
        sets = self._unit_sets(ctx)
        for set_name, members in sets.items():
            rows.population("units", len(members), set_name)
        curves = {}
        for target in (*cfg.blocks, *sets):
            size = self._size(ctx, target, sets)
            orders = [torch.randperm(size, generator=gen) for _ in range(cfg.draws)]
            full: Scored | None = None
            per_fraction: list[list[Scored]] = []
            for f in cfg.fractions:
                k = round(f * size)
                if k == 0:  # nothing cut: the run's own network
                    per_fraction.append([intact])
                elif k == size:  # everything cut: the same lesion in every draw
                    if full is None:
                        full = scored(ctx, self._lesioned(ctx, target, 1.0, orders[0], sets, values), problems, budget)
                    per_fraction.append([full])
                else:
                    per_fraction.append(
                        [scored(ctx, self._lesioned(ctx, target, f, o, sets, values), problems, budget) for o in orders]
                    )
            summary = [summarise(draws, w, v, q) for draws in per_fraction]
            steps = np.arange(len(cfg.fractions))
            rows.population("fraction", cfg.fractions, target, steps)
            rows.population("draws", [len(d) for d in per_fraction], target, steps)
            rate, rate_ci = np.stack([s[0] for s in summary]), np.stack([s[1] for s in summary])  # (F, K), (F, 2, K)
            step, step_ci = np.stack([s[2] for s in summary]), np.stack([s[3] for s in summary])
            for j, name in enumerate(RATES):
                key = name.replace(" ", "_")
                rows.population(key, rate[:, j], target, steps)
                rows.population(f"{key}_lo", rate_ci[:, 0, j], target, steps)
                rows.population(f"{key}_hi", rate_ci[:, 1, j], target, steps)
            for j in range(step.shape[1]):
                rows.population(f"mean_step_theta{j + 1}", step[:, j], target, steps)
                rows.population(f"mean_step_theta{j + 1}_lo", step_ci[:, 0, j], target, steps)
                rows.population(f"mean_step_theta{j + 1}_hi", step_ci[:, 1, j], target, steps)
            reached = intact.hits[:, 0].sum() / m
            rows.population("half_intact_fraction", half_point(np.array(cfg.fractions), rate[:, 0], reached), target)
            curves[target] = (rate[:, 0], rate_ci[:, 0, 0], rate_ci[:, 1, 0])
        if cfg.figures:
            artifacts.append(self._figure(ctx, curves))
        return ProbeResult(rows, artifacts)

    def _figure(self, ctx: ProbeContext, curves: Mapping[str, tuple[np.ndarray, ...]]) -> tuple[str, Path]:
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for target, (m, lo, hi) in curves.items():
            ax.plot(self.config.fractions, 100 * m, marker="o", label=target)
            ax.fill_between(self.config.fractions, 100 * lo, 100 * hi, alpha=0.2)
        ax.set_xlabel("fraction lesioned")
        ax.set_ylabel(f"reached % ({100 * self.config.level:g} % bootstrap CI)")
        ax.legend(fontsize=7)
        return ctx.figure(fig, "lesion")


def scored(ctx: ProbeContext, model: Network, problems: Problems, budget: np.ndarray) -> Scored:
    """``model`` driven and scored as the run scored its own network (``ProbeContext.score``:
    the run's rollout, settle steps and per-task budget, chained if the run was)."""
    ev = ctx.score(problems, budget, model)
    outcome = ev.scores.outcome
    hits = np.stack([outcome == k for k in OUTCOMES] + [ev.scores.thick_contact.astype(bool), folded(ev.moved_by)], -1)
    return Scored(hits.astype(float), ev.moved_by, ev.steps.astype(float), ev.mean_step)


def summarise(
    draws: list[Scored], w: np.ndarray, v: np.ndarray, q: list[float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean over draws of each rate and mean step, and their percentile bootstrap
    intervals: replicate b weights problem i by ``w[b, i]`` and draw d by ``v[b, d]``
    (resampling counts); a single draw (a deterministic lesion) stands for all of them.

    The rates are counted in integers (exact in float64), so a draw-independent outcome
    gives exactly the single draw's rate, and the intact point exactly the run's own."""
    d, m, total = len(draws), w.shape[1], v.shape[1]
    hits = np.stack([s.hits for s in draws])  # (D, n, K)
    rate = hits.sum(axis=(0, 1)) / (d * m)
    step = np.mean(np.stack([s.mean_step for s in draws]), axis=0)
    counts = w @ hits  # (D, B, K) resampled counts per draw: integers, exact in float64
    moved = w @ np.stack([s.moved for s in draws])  # (D, B, joints)
    taken = np.maximum(w @ np.stack([s.steps for s in draws]).T, 1).T  # (D, B)
    dw = v.T if d == total else np.full((1, len(w)), float(total))  # (D, B); one draw stands for all
    rate_b = (dw[..., None] * counts).sum(0) / (total * m)
    step_b = (dw[..., None] * moved / taken[..., None]).sum(0) / total
    return rate, np.quantile(rate_b, q, axis=0), step, np.quantile(step_b, q, axis=0)


def half_point(fractions: np.ndarray, reached: np.ndarray, intact: float) -> float:
    """First fraction (interpolated) where ``reached`` falls below half of ``intact``."""
    below = np.flatnonzero(reached < intact / 2)
    if not len(below):
        return float("nan")
    i = below[0]
    if i == 0:
        return float(fractions[0])
    f0, f1, r0, r1 = fractions[i - 1], fractions[i], reached[i - 1], reached[i]
    return float(f0 + (r0 - intact / 2) / (r0 - r1) * (f1 - f0))


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "lesion",
            Lesion,
            LesionConfig,
            "Graded lesions of blocks or unit sets, re-scored: outcome curves with CIs, mean step (§4.6).",
        )
    ]

"""Probe ``lesion`` (graded; the question §4.6 leaves open): graceful, threshold or
specific failure?

Each target — a named connection block, or a named set of units (``layer:index``, listed
or ``selected`` from another probe's results on the run, e.g. the units bimanual classed
exclusively bilateral) — is
lesioned at every fraction with ``draws`` random draws (a block: that fraction of its
weights zeroed; a unit set: that fraction of its units silenced, i.e. every weight
carrying their activity out zeroed), and the network is re-scored on ``n`` of the run's
own evaluation problems. Rows per target × fraction: each outcome rate's mean and 95 %
interval over draws, the per-joint mean step (the "arms fold" claim), and per target the
fraction at which *reached* falls below half of intact (linear interpolation; NaN if it
never does).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np
import torch
from pydantic import Field, field_validator

from callosum.framework import hookimpl
from callosum.framework.components import Component, ComponentConfig
from callosum.framework.probes import ProbeContext, ProbeResult, RunShape, pyplot
from callosum.framework.drive.rollout import evaluate
from callosum.framework.drive.scoring import OUTCOMES
from callosum.plugins.probes import stats

if TYPE_CHECKING:
    from callosum.framework.learn.networks import Network


class UnitSelection(ComponentConfig):
    """Units another probe picked out on this run: those with a row of ``probe`` named
    ``name`` (at ``condition``, with ``value`` if given), e.g. bimanual's
    ``class`` at ``exclusively-bilateral``. That probe must have finished on the run."""

    probe: str
    name: str
    condition: str | None = None
    value: float | None = None


class LesionConfig(ComponentConfig):
    blocks: tuple[str, ...] = Field((), description="connection blocks to lesion, e.g. 'left->right'")
    units: dict[str, tuple[str, ...]] = Field(
        default_factory=dict, description="named unit sets, e.g. {bilateral = ['left:3', 'right:7']}"
    )
    selected: dict[str, UnitSelection] = Field(
        default_factory=dict, description="named unit sets chosen by an earlier probe's results"
    )
    fractions: tuple[float, ...] = Field((0.0, 0.25, 0.5, 0.75, 1.0), min_length=1)
    draws: int = Field(3, ge=1, description="random draws per fraction (one where the lesion is deterministic)")
    n: int = Field(500, ge=1, description="evaluation problems re-scored per lesion")
    figures: bool = True

    @field_validator("fractions")
    @classmethod
    def _unit_interval(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(not 0.0 <= f <= 1.0 for f in v):
            raise ValueError("lesion fractions must lie in [0, 1]")
        return tuple(sorted(set(v)))


def silence(model: Network, units: list[tuple[str, int]]) -> None:
    """Zero every weight that carries these units' activity out of their layer."""
    with torch.no_grad():
        for name, block in model.blocks.items():
            source = name.split("->")[0]
            cols = [i for layer, i in units if layer == source]
            if cols:
                cast(torch.nn.Linear, block).weight[:, cols] = 0.0  # ModuleDict items are typed Module


def unit_list(names: tuple[str, ...]) -> list[tuple[str, int]]:
    return [(n.rsplit(":", 1)[0], int(n.rsplit(":", 1)[1])) for n in names]


class Lesion:
    def __init__(self, config: LesionConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        cfg = self.config
        if not cfg.blocks and not cfg.units and not cfg.selected:
            return "give 'blocks', 'units' or 'selected' to lesion"
        missing = [b for b in cfg.blocks if b not in shape.network.blocks]
        if missing:
            return f"no block {missing[0]!r} (blocks: {', '.join(shape.network.blocks)})"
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

    def _lesioned(
        self, ctx: ProbeContext, target: str, fraction: float, gen: torch.Generator, sets: dict[str, tuple[str, ...]]
    ) -> Network:
        model = copy.deepcopy(ctx.model)
        if target in self.config.blocks:
            model.lesion(target, fraction, gen)
        else:
            units = unit_list(sets[target])
            chosen = torch.randperm(len(units), generator=gen)[: round(fraction * len(units))]
            silence(model, [units[i] for i in chosen.tolist()])
        return model

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg = self.config
        problems = ctx.problems(cfg.n)
        gen = torch.Generator().manual_seed(int(ctx.rng.integers(2**31)))
        rows, artifacts = ctx.rows(), []
        names = [*OUTCOMES, "thick contact"]

        def scored(model: Network) -> np.ndarray:
            ev = evaluate(model, ctx.body, ctx.task, problems, ctx.rollout, settle=ctx.settle)
            rates = ev.scores.rates()
            return np.array([rates[k] for k in names] + list(ev.mean_step))

        intact = scored(ctx.model)
        sets = self._unit_sets(ctx)
        for set_name, members in sets.items():
            rows.population("units", len(members), set_name)
        curves = {}
        for target in (*cfg.blocks, *sets):
            means, los, his = [], [], []
            for f in cfg.fractions:
                draws = 1 if f in (0.0, 1.0) else cfg.draws
                samples = np.stack(
                    [intact if f == 0.0 else scored(self._lesioned(ctx, target, f, gen, sets)) for _ in range(draws)]
                )
                m, lo, hi = stats.mean_ci(samples)
                means.append(m)
                los.append(lo)
                his.append(hi)
            mean, lo, hi = np.array(means), np.array(los), np.array(his)
            steps = np.arange(len(cfg.fractions))
            rows.population("fraction", cfg.fractions, target, steps)
            for j, name in enumerate(names):
                key = name.replace(" ", "_")
                rows.population(key, mean[:, j], target, steps)
                rows.population(f"{key}_lo", lo[:, j], target, steps)
                rows.population(f"{key}_hi", hi[:, j], target, steps)
            for j in range(mean.shape[1] - len(names)):
                rows.population(f"mean_step_theta{j + 1}", mean[:, len(names) + j], target, steps)
            rows.population("half_intact_fraction", half_point(np.array(cfg.fractions), mean[:, 0], intact[0]), target)
            curves[target] = (mean[:, 0], lo[:, 0], hi[:, 0])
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
        ax.set_ylabel("reached %")
        ax.legend(fontsize=7)
        return ctx.figure(fig, "lesion")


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

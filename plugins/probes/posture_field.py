"""Probe ``posture-field`` (Kettner; Figs. 12, 34): activity as a function of one hand's
workspace position.

Each hand in turn is placed on a ``grid`` × ``grid`` grid over its central workspace
(the other arm at ``other``; postures outside the joint limits or not safe are left
out), the network sees the posture with no target (a recurrent net after settling
there), and each unit's field is fitted by the planar gain field a + b·x + c·y (R²,
gradient b, c). ``saturated`` is the fraction of the field below 0.1 or above 0.9 of
the unit's range: a sharply bounded field is mostly saturated with a narrow edge.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from callosum.framework import hookimpl
from callosum.framework.components import Component, ComponentConfig
from callosum.framework.probes import ProbeContext, ProbeResult, RunShape, unit_panels
from callosum.plugins.probes import stats, trials

SIDES: tuple[Literal["left", "right"], ...] = ("left", "right")


class PostureFieldConfig(ComponentConfig):
    hands: tuple[Literal["left", "right"], ...] = Field(SIDES, min_length=1, description="which hands to move")
    grid: int = Field(15, ge=3, description="grid points per workspace axis")
    other: tuple[float, float, float, float] = Field(
        (100.0, 80.0, 100.0, 80.0), description="posture of the arm held still (degrees)"
    )
    figures: bool = True


class PostureField:
    def __init__(self, config: PostureFieldConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        return None

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg = self.config
        rows, artifacts = ctx.rows(), []
        for side in cfg.hands:
            h = SIDES.index(side)
            points = trials.grid_points(trials.hand_box(ctx.body, ctx.rng, h, 2.0, 98.0), cfg.grid)
            q, ok = trials.one_hand_postures(ctx.body, h, points, np.array(cfg.other))
            rec = ctx.collect(trials.resting_problems(ctx.task, q[ok]), steps=1, condition=side)
            z = rec.activity[:, rec.onset].T.astype(float)  # (unit, point)
            xy = points[ok]
            fit = stats.planar_fit(xy[:, 0], xy[:, 1], z)
            span = z.max(1, keepdims=True) - z.min(1, keepdims=True)
            rel = (z - z.min(1, keepdims=True)) / np.maximum(span, 1e-12)
            for name in ("a", "b", "c", "r2"):
                rows.per_unit(name, fit[name], side)
            rows.per_unit("range", span[:, 0], side)
            rows.per_unit("saturated", ((rel < 0.1) | (rel > 0.9)).mean(1), side)
            rows.population("points", ok.sum(), side)
            rows.population("mean_r2", fit["r2"].mean(), side)
            if cfg.figures:
                artifacts.append(self._figure(ctx, side, points, ok, z))
        return ProbeResult(rows, artifacts)

    def _figure(self, ctx: ProbeContext, side: str, points: np.ndarray, ok: np.ndarray, z: np.ndarray) -> tuple:
        g = self.config.grid
        fig, panels = unit_panels(ctx.units.names(), (1.5, 1.5))
        extent = (points[:, 0].min(), points[:, 0].max(), points[:, 1].min(), points[:, 1].max())
        for u, ax in enumerate(panels):
            ax.set_axis_off()
            full = np.full(g * g, np.nan)
            full[ok] = z[u]
            ax.imshow(full.reshape(g, g), origin="lower", extent=extent, vmin=0, vmax=1, cmap="viridis")
        fig.suptitle(f"posture fields, {side} hand", fontsize=9)
        return ctx.figure(fig, f"posture_field_{side}")


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "posture-field",
            PostureField,
            PostureFieldConfig,
            "Activity vs one hand's workspace position, planar gain-field fit R² (Figs. 12, 34).",
        )
    ]

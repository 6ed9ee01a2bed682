"""Planner ``nf1``: the dissertation's NF1 wavefront planner with line-of-sight smoothing.

For ``two-arm-planar`` and bodies derived from it, numba code specialised to that body
(its four joints, segment pairs and touch surface; posture and touch goals). For any
other body, the same algorithm through the body's public interface
(:mod:`callosum.plugins.planners.nf1_grid`; posture goals only).
"""

from __future__ import annotations

from typing import Callable, TYPE_CHECKING

import numba
import numpy as np
from pydantic import Field

from callosum.api import Component, ComponentConfig, Trajectories, hookimpl
from callosum.framework.plan.cmaps import config_space_map
from callosum.plugins.planners.nf1_grid import NF1GridPlanner
from callosum.plugins.two_arm_planar.body import TwoArmPlanar
from callosum.plugins.two_arm_planar.planners import nf1_kernels as K
from callosum.plugins.two_arm_planar.planners.touch_data import EMPTY_FIELDS, EMPTY_INDEX, sensors_per_side, touch_data

if TYPE_CHECKING:
    from callosum.api import Body, Problems, Task


class NF1Config(ComponentConfig):
    eta: float = Field(1.0, gt=0, description="step length, degrees (Euclidean in joint space)")
    resolution: int = Field(32, ge=4, le=64, description="map cells per joint")
    max_steps: int = Field(2000, gt=0, description="step budget per trajectory")
    chunk: int = Field(256, gt=0, description="tasks per parallel batch (bounds memory)")
    cell_step: float = Field(
        0.25, gt=0, le=5, description="spacing of the free-cell samples along a line of sight, degrees"
    )
    touch_offset: float = Field(0.25, ge=0, lt=1, description="self-touch aim off the surface, × sensor radius")


class NF1Planner:
    """Plans each task on the body's configuration-space map (safe cells only).

    Posture goals: the wavefront seeds are the free cells around the goal that see the
    goal in a straight line, and it stops at the first free cell that sees the start;
    the tasks that share a goal posture share its wavefront (each start enters it where
    it alone would have, so a plan does not depend on the others).
    Touch targets (``target_pos``, an arc position): descent in the pre-computed field of
    the nearest sensor, then the final adjustment toward the exact target. The cell path
    is smoothed by always heading for the furthest visible path point. Visibility is
    checked on the grid (free cells sampled every ``cell_step``) and certified with the
    exact geometry along the whole line, so every trajectory is collision-free under the
    continuous check, not only on the grid. A body that is not a :class:`TwoArmPlanar`
    is planned by :class:`~callosum.plugins.planners.nf1_grid.NF1GridPlanner` (posture
    goals only; ``touch_offset`` unused).
    """

    def __init__(self, config: NF1Config) -> None:
        self.config = config

    def plan(
        self,
        body: Body,
        task: Task,
        problems: Problems,
        progress: Callable[[int], None] | None = None,
    ) -> Trajectories:
        if not isinstance(body, TwoArmPlanar):
            return NF1GridPlanner(self.config).plan(body, task, problems, progress)
        cfg = self.config
        grid = K.grid_of(config_space_map(body, cfg.resolution))
        starts = np.ascontiguousarray(problems["start"], dtype=float)
        goals = np.ascontiguousarray(task.goal_postures(body, problems), dtype=float)
        arcs = np.ascontiguousarray(problems.get("target_pos", np.full(len(starts), np.nan)), dtype=float)
        fields, index = EMPTY_FIELDS, EMPTY_INDEX
        if np.isfinite(arcs).any():
            data = touch_data(body, cfg.resolution)
            fields, index = data.fields, data.index
        radius = body.config.sensor_radius
        touch = K.Touch(fields, index, radius, cfg.touch_offset * radius, sensors_per_side(body))
        geom, steps = K.geometry_of(body), K.Steps(cfg.eta, cfg.cell_step, cfg.max_steps)
        order = K.goal_groups(goals, arcs)[0]  # the tasks of a goal in one chunk: one wavefront
        shuffled = not np.array_equal(order, np.arange(len(order)))
        if shuffled:
            starts, goals, arcs = starts[order], goals[order], arcs[order]
        parts = []
        for lo in range(0, len(starts), cfg.chunk):
            hi = min(lo + cfg.chunk, len(starts))
            q, p, lengths, _status = K.plan_batch(
                starts[lo:hi], goals[lo:hi], arcs[lo:hi], grid, geom, touch, steps, numba.get_num_threads()
            )
            width = int(lengths.max())
            parts.append(Trajectories(q[:, :width], lengths, cfg.max_steps, p[:, :width]))
            if progress:
                progress(hi - lo)
        plans = Trajectories.concatenate(parts)
        return plans.subset(np.argsort(order)) if shuffled else plans


@hookimpl
def callosum_planners() -> list[Component]:
    return [
        Component(
            name="nf1",
            factory=NF1Planner,
            config=NF1Config,
            summary="NF1 wavefront + fixed-order descent + line-of-sight smoothing (DESIGN §4).",
        )
    ]

"""Planner ``nf1-one-arm``: nf1, except that an idle arm stays where it is.

nf1 plans in all four joints, so on a one-target task its cell path may move the idle arm
(the one whose goal is its start) out of the moving arm's way and bring it back: in 6.3 %
of Table 2's one-target teacher trajectories the idle hand leaves the task's tolerance on
the way even after ``training.still_idle_teacher`` (``callosum report idle-arm``). A network
that copies such a detour must remember where the idle arm started, which nothing in its
input says. This planner first plans every task that has idle joints (goal angle equal
to start angle) on the map with those joints confined to their start cell, that is in
the moving joints' slice, holds the idle joints exactly at their start along the result,
and keeps that plan where it is certified collision-free and in bounds. Every other
task, and any slice plan that fails, is nf1's own plan (docs/decisions.md, "One-arm
planner").
"""

from __future__ import annotations

from typing import Callable, TYPE_CHECKING

import numba
import numpy as np

from callosum.api import Component, Trajectories, as_problems, hookimpl
from callosum.framework.plan.cmaps import config_space_map
from callosum.plugins.two_arm_planar.planners import nf1_kernels as K
from callosum.plugins.two_arm_planar.planners.nf1 import NF1Config, NF1Planner
from callosum.plugins.two_arm_planar.planners.touch_data import EMPTY_FIELDS, EMPTY_INDEX
from callosum.plugins.two_arm_planar.body import require_two_arm

if TYPE_CHECKING:
    from callosum.api import Body, Problems, Task


class NF1OneArmPlanner(NF1Planner):
    """:class:`NF1Planner` with each idle joint held at its start where the moving joints'
    slice of the map connects start and goal (same config as ``nf1``)."""

    def plan(
        self,
        body: Body,
        task: Task,
        problems: Problems,
        progress: Callable[[int], None] | None = None,
    ) -> Trajectories:
        require_two_arm(body, "planner nf1-one-arm")
        starts = np.ascontiguousarray(problems["start"], dtype=float)
        goals = np.asarray(task.goal_postures(body, problems), dtype=float)
        posture_goal = ~np.isfinite(np.asarray(problems.get("target_pos", np.full(len(starts), np.nan)), dtype=float))
        idle = (goals == starts) & posture_goal[:, None]  # NaN goals compare False
        rows = np.flatnonzero(idle.any(axis=1))
        sliced, planned = self._plan_in_slices(body, starts[rows], goals[rows], idle[rows])
        kept = planned & _certified(body, sliced)
        if progress and kept.any():
            progress(int(kept.sum()))
        rest = np.setdiff1d(np.arange(len(starts)), rows[kept])
        parts, order = [sliced.subset(kept)], [rows[kept]]
        if len(rest):
            subset = as_problems({k: np.asarray(v)[rest] for k, v in problems.items()})
            parts.append(super().plan(body, task, subset, progress))
            order.append(rest)
        merged = Trajectories.concatenate(parts)
        return merged.subset(np.argsort(np.concatenate(order), kind="stable"))

    def _plan_in_slices(
        self, body: Body, starts: np.ndarray, goals: np.ndarray, idle: np.ndarray
    ) -> tuple[Trajectories, np.ndarray]:
        """Plans on the map restricted to each task's idle joints' start cells (one map per
        distinct slice, its tasks planned together), idle joints then set to their start;
        and per task whether its slice connected start and goal."""
        cfg = self.config
        grid = K.grid_of(config_space_map(body, cfg.resolution))
        r = grid.r
        cells = np.clip(np.floor((starts - grid.lo) / grid.width).astype(np.int64), 0, r - 1)
        geom, steps = K.geometry_of(body), K.Steps(cfg.eta, cfg.cell_step, cfg.max_steps)
        touch = K.Touch(EMPTY_FIELDS, EMPTY_INDEX, body.config.sensor_radius, 0.0, 1)
        n = len(starts)
        q = np.full((n, cfg.max_steps + 1, 4), np.nan)
        p = np.full_like(q, np.nan)
        lengths, status = np.ones(n, dtype=np.int64), np.full(n, -1, dtype=np.int64)
        slices, group = np.unique(np.where(idle, cells, -1), axis=0, return_inverse=True)
        for g, key in enumerate(slices):
            members = np.flatnonzero(group.ravel() == g)
            sub = K.sliced(grid, key)
            arcs = np.full(len(members), np.nan)
            threads = numba.get_num_threads()
            plans = K.plan_batch(starts[members], goals[members], arcs, sub, geom, touch, steps, threads)
            q[members], p[members], lengths[members], status[members] = plans
        hold = idle[:, None, :] & np.isfinite(q)
        q, p = np.where(hold, starts[:, None, :], q), np.where(hold, starts[:, None, :], p)
        width = int(lengths.max(initial=1))
        return Trajectories(q[:, :width], lengths, cfg.max_steps, p[:, :width]), status == K.OK


def _certified(body: Body, traj: Trajectories) -> np.ndarray:
    """Per trajectory: collision-free under the certified continuous check and in bounds
    at every posture."""
    clear = body.polyline_check(traj.postures, traj.lengths)[1] < 0
    valid = np.arange(traj.postures.shape[1])[None, :] < traj.lengths[:, None]
    return clear & (body.in_bounds(traj.postures) | ~valid).all(axis=1)


@hookimpl
def callosum_planners() -> list[Component]:
    return [
        Component(
            name="nf1-one-arm",
            factory=NF1OneArmPlanner,
            config=NF1Config,
            summary="nf1 with each idle arm held at its start where the moving arm's slice of the map allows.",
        )
    ]

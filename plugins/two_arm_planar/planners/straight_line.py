"""Planner ``straight-line``: straight to the goal in joint space, blind to collisions.

Posture goals work for any body (only the goal postures and η are used). Its touch goals
come from the nf1 kernels, numba code specialised to the two-arm planar body: touch
targets are planned for ``two-arm-planar`` and bodies derived from it, and refused
(ValueError) for any other body.
"""

from __future__ import annotations

from typing import Callable, TYPE_CHECKING

import numpy as np
from pydantic import Field

from callosum.api import Component, ComponentConfig, Trajectories, hookimpl
from callosum.plugins.two_arm_planar.body import TwoArmPlanar
from callosum.plugins.two_arm_planar.planners import nf1_kernels as K
from callosum.plugins.two_arm_planar.planners.touch_data import sensors_per_side, touch_data

if TYPE_CHECKING:
    from callosum.api import Body, Problems, Task


class StraightLineConfig(ComponentConfig):
    eta: float = Field(1.0, gt=0, description="step length, degrees (Euclidean in joint space)")
    resolution: int = Field(32, ge=4, le=64, description="touch-target grid: cells per joint")
    touch_offset: float = Field(0.25, ge=0, lt=1, description="self-touch aim off the surface, × sensor radius")


class StraightLinePlanner:
    """The dissertation's baseline: q moves by η toward the goal until it gets there.

    A touch target's goal is the touching posture of the target's sensor nearest the
    start (a cell centre of the touch grid), finally adjusted toward the exact target as
    the nf1 planner does. A problem without a goal posture (a NaN row of
    ``goal_postures``: a target out of reach) stays at its start. Scoring then shows how
    often such movements collide.
    """

    def __init__(self, config: StraightLineConfig) -> None:
        self.config = config

    def plan(
        self,
        body: Body,
        task: Task,
        problems: Problems,
        progress: Callable[[int], None] | None = None,
    ) -> Trajectories:
        eta = self.config.eta
        start = np.asarray(problems["start"], dtype=float)
        goal = np.array(task.goal_postures(body, problems), dtype=float)
        arcs = np.asarray(problems.get("target_pos", np.full(len(start), np.nan)), dtype=float)
        touch = np.isfinite(arcs)
        if touch.any():
            if not isinstance(body, TwoArmPlanar):
                raise ValueError(
                    f"straight-line: touch targets (target_pos) need the two-arm planar body's touch "
                    f"geometry; body {type(body).__name__} has none (posture goals only)"
                )
            goal[touch] = self._touch_goals(body, start[touch], arcs[touch])
        lost = ~np.isfinite(goal).all(axis=1)  # no goal posture (a target out of reach): stay at the start
        goal[lost] = start[lost]
        dist = np.linalg.norm(goal - start, axis=1)
        steps = np.ceil(dist / eta).astype(np.int64)
        width = int(steps.max()) + 1
        travelled = np.minimum(np.arange(width)[None, :] * eta, dist[:, None])
        unit = np.divide(goal - start, dist[:, None], out=np.zeros_like(start), where=dist[:, None] > 0)
        q = start[:, None, :] + travelled[..., None] * unit[:, None, :]
        lengths = steps + 1
        valid = np.arange(width)[None, :] < lengths[:, None]
        q = np.where(valid[..., None], q, np.nan)
        targets = np.where(valid[..., None], goal[:, None, :], np.nan)
        if progress:
            progress(len(start))
        return Trajectories(q, lengths, int(steps.max()), targets)

    def _touch_goals(self, body: Body, start: np.ndarray, arcs: np.ndarray) -> np.ndarray:
        data = touch_data(body, self.config.resolution)
        cells, offsets = data.sensor_cells()
        radius = body.config.sensor_radius
        touch = K.Touch(data.fields, data.index, radius, self.config.touch_offset * radius, sensors_per_side(body))
        return K.nearest_touch_goals(
            np.ascontiguousarray(start),
            np.ascontiguousarray(arcs),
            cells,
            offsets,
            K.grid_of(data.cmap),
            K.geometry_of(body),
            touch,
        )


@hookimpl
def callosum_planners() -> list[Component]:
    return [
        Component(
            name="straight-line",
            factory=StraightLinePlanner,
            config=StraightLineConfig,
            summary="Straight joint-space line to the goal, ignoring collisions (baseline).",
        )
    ]

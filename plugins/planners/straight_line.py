"""Planner ``straight-line``: straight to the goal in joint space, blind to collisions."""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np
from pydantic import Field

from framework import hookimpl
from framework.components import Component, ComponentConfig
from framework.trajectories import Trajectories


class StraightLineConfig(ComponentConfig):
    eta: float = Field(1.0, gt=0, description="step length, degrees (Euclidean in joint space)")


class StraightLinePlanner:
    """The dissertation's baseline: q moves by η toward the goal until it gets there.

    Scoring then shows how often such a movement would collide (DESIGN §1 calibration).
    """

    def __init__(self, config: StraightLineConfig) -> None:
        self.config = config

    def plan(
        self,
        body: Any,
        task: Any,
        problems: Mapping[str, np.ndarray],
        progress: Callable[[int], None] | None = None,
    ) -> Trajectories:
        eta = self.config.eta
        start = np.asarray(problems["start"], dtype=float)
        goal = np.asarray(task.goal_postures(problems), dtype=float)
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

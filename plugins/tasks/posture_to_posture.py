"""Task ``posture-to-posture`` (DESIGN §5): move from a start posture to a goal posture."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from pydantic import Field

from framework import hookimpl
from framework.components import Component, ComponentConfig
from plugins.tasks.sampling import HardSamplerConfig, sample_safe_postures


class PostureToPostureConfig(ComponentConfig):
    sampler: HardSamplerConfig = HardSamplerConfig()
    tolerance: float = Field(1.0, gt=0, description="reached = within this (max-norm, degrees) of the goal")


class PostureToPosture:
    """Input: current q (4) + goal q (4), each angle a linear unit (q − mid) / half-range.

    ``input_sides`` tells segregated architectures which input units belong to which arm.
    """

    problem_keys = ("start", "goal")
    n_inputs = 8
    input_sides = {"left": (0, 1, 4, 5), "right": (2, 3, 6, 7)}

    def __init__(self, config: PostureToPostureConfig) -> None:
        self.config = config

    def sample(self, body: Any, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        start = sample_safe_postures(body, n, rng, self.config.sampler)
        goal = sample_safe_postures(body, n, rng, self.config.sampler)
        return {"start": start, "goal": goal}

    def load_problems(self, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Validate a problems file's arrays: ``start`` and ``goal``, both (n, 4) degrees."""
        missing = [k for k in self.problem_keys if k not in arrays]
        if missing:
            raise ValueError(f"problems file lacks array(s) {missing}; needs {list(self.problem_keys)}")
        start, goal = (np.asarray(arrays[k], dtype=float) for k in self.problem_keys)
        if start.ndim != 2 or start.shape[1] != 4 or start.shape != goal.shape:
            raise ValueError(f"start and goal must both be (n, 4); got {start.shape} and {goal.shape}")
        if not (np.isfinite(start).all() and np.isfinite(goal).all()):
            raise ValueError("start and goal must be finite")
        return {"start": start, "goal": goal}

    def goal_postures(self, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        return problems["goal"]

    def reached(self, q: np.ndarray, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        """(n, T) bool: posture within ``tolerance`` of the goal on every joint."""
        goal = problems["goal"][:, None, :]
        with np.errstate(invalid="ignore"):
            return np.max(np.abs(q - goal), axis=-1) <= self.config.tolerance

    def encode(self, q: np.ndarray, problems: Mapping[str, np.ndarray], body: Any) -> np.ndarray:
        lo, hi = body.joint_limits
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        goal = problems["goal"].reshape((len(q),) + (1,) * (q.ndim - 2) + (4,))
        goal = np.broadcast_to(goal, q.shape)
        return np.concatenate([(q - mid) / half, (goal - mid) / half], axis=-1)


@hookimpl
def callosum_tasks() -> list[Component]:
    return [
        Component(
            name="posture-to-posture",
            factory=PostureToPosture,
            config=PostureToPostureConfig,
            summary="Reach a goal posture from a random-but-hard start; linear 8-unit input.",
        )
    ]

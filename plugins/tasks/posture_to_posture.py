"""Task ``posture-to-posture`` (DESIGN §5): move from a start posture to a goal posture."""

from __future__ import annotations

from typing import Mapping, TYPE_CHECKING

import numpy as np
from pydantic import Field

from callosum.api import Component, ComponentConfig, hookimpl
from callosum.plugins.tasks.codes import broadcast_rows, linear_code
from callosum.plugins.tasks.problems import require_arrays
from callosum.plugins.tasks.sampling import (
    ContinuousConfig,
    HardSamplerConfig,
    chain_starts,
    holds,
    sample_safe_postures,
)

if TYPE_CHECKING:
    from callosum.api import Body


class PostureToPostureConfig(ComponentConfig):
    sampler: HardSamplerConfig = HardSamplerConfig()
    tolerance: float = Field(1.0, gt=0, description="reached = within this (max-norm, degrees) of the goal")
    continuous: ContinuousConfig = ContinuousConfig()


class PostureToPosture:
    """Input: current q (n_joints) + goal q (n_joints), each angle a linear unit.

    ``input_sides`` tells segregated architectures which input units belong to which
    effector: its joints' current and goal angles (two-arm body: left (0, 1, 4, 5)).
    """

    problem_keys = ("start", "goal")

    def __init__(self, config: PostureToPostureConfig, body: Body) -> None:
        self.config = config
        j = self.n_joints = body.n_joints
        self.n_inputs = 2 * j
        self.input_sides = {e.name: (*e.joints, *(j + k for k in e.joints)) for e in body.effectors}

    def sample(self, body: Body, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        cfg = self.config
        if cfg.continuous.enabled:
            postures = sample_safe_postures(body, n + 1, rng, cfg.sampler)
            start, goal = chain_starts(postures[0], postures[1:]), postures[1:]
        else:
            start = sample_safe_postures(body, n, rng, cfg.sampler)
            goal = sample_safe_postures(body, n, rng, cfg.sampler)
        return {"start": start, "goal": goal, "hold": holds(n, rng, cfg.continuous)}

    def load_problems(self, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """A problems file's ``start`` and ``goal``, both (n, n_joints) degrees."""
        return require_arrays(arrays, {"start": (self.n_joints,), "goal": (self.n_joints,)})

    def goal_postures(self, body: Body, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        return problems["goal"]

    def reached(
        self, body: Body, q: np.ndarray, problems: Mapping[str, np.ndarray], strict: bool = False
    ) -> np.ndarray:
        """(n, T) bool: posture within ``tolerance`` of the goal on every joint (already
        strict: ``strict`` changes nothing)."""
        with np.errstate(invalid="ignore"):
            return np.max(np.abs(q - broadcast_rows(problems["goal"], q)), axis=-1) <= self.config.tolerance

    def withheld(self, problems: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """No target yet: the goal is the start posture itself (a "hold" command)."""
        return {**problems, "goal": problems["start"]}

    def encode(self, body: Body, q: np.ndarray, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        goal = np.broadcast_to(broadcast_rows(problems["goal"], q), q.shape)
        return np.concatenate([linear_code(q, body), linear_code(goal, body)], axis=-1)


@hookimpl
def callosum_tasks() -> list[Component]:
    return [
        Component(
            name="posture-to-posture",
            factory=PostureToPosture,
            config=PostureToPostureConfig,
            summary="Reach a goal posture from a random-but-hard start; linear 2 × n_joints input.",
        )
    ]

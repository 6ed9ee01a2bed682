"""Tasks ``motornet-reach`` (MotorNet's random-target reach) and ``motornet-centre-out``
(reaching to 8 targets around a centre posture, for the probes), for one arm or each
hand of the bimanual body.

Problems: ``start`` (n, n_joints), ``targets`` (n, k, 2) in metres and ``target_mask``
(n, k), which hands are cued. An uncued hand's target is where it starts: it holds still
(the visual-target task's idle arm). The network's input is MotorNet's observation per
arm, arm by arm: the target (2), the hand (2: MotorNet's vision) and the proprioception
(12: muscle lengths / optimal lengths, velocities / vmax), read from the body's whole
state (:meth:`MotorNetReach.encode_state`); :meth:`MotorNetReach.encode` of bare postures
reads the state at rest there. A hand has reached when it is within ``radius`` of its target.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import numpy as np
import torch
from pydantic import Field

from callosum.api import COLLIDING, Array, ComponentConfig, Problems, as_problems, problem_arrays
from callosum_motornet.arms import MuscleArms, State

PER_ARM = 16  # target 2, hand 2, proprioception 12


class ReachConfig(ComponentConfig):
    radius: float = Field(0.02, gt=0, description="a hand within this of its target has reached it, m")
    cued: Literal["all", "one", "mixed"] = Field(
        "all", description="hands cued per problem: every hand, one at random, or one or all (a third each way)"
    )


class CentreOutConfig(ReachConfig):
    distance: float = Field(0.1, gt=0, description="target distance from the start hand, m")
    n_targets: int = Field(8, ge=1, description="directions, evenly spaced from 0° (rightward)")
    shoulder: float = Field(45.0, description="the centre posture's shoulder angle, degrees")
    elbow: float = Field(90.0, description="the centre posture's elbow angle, degrees")


class MotorNetReach:
    """The shared task: what a problem is, the input code and the goal test."""

    problem_keys = ("start", "targets", "target_mask")

    def __init__(self, config: ReachConfig, body: MuscleArms) -> None:
        if not isinstance(body, MuscleArms):
            raise ValueError("the motornet tasks need a motornet body (motornet-arm26, motornet-bimanual-arm26)")
        self.config = config
        self.body = body  # a task is built for its body: ``withheld`` places the hands
        self.k = body.k
        self.n_inputs = PER_ARM * body.k
        self.input_sides: Mapping[str, tuple[int, ...]] = {
            name: tuple(range(PER_ARM * a, PER_ARM * (a + 1))) for a, name in enumerate(body.arm_names)
        }

    # -- problems --------------------------------------------------------------------

    def _cues(self, n: int, rng: np.random.Generator) -> np.ndarray:
        mask = np.ones((n, self.k), dtype=bool)
        if self.k == 1 or self.config.cued == "all":
            return mask
        one = np.eye(self.k, dtype=bool)[rng.integers(0, self.k, n)]
        if self.config.cued == "one":
            return one
        return np.where((rng.random(n) < 1 / 3)[:, None], mask, one)

    def _problems(self, body: MuscleArms, start: Array, targets: Array, mask: Array) -> Problems:
        hands = body.forward(start)[:, [e.tip for e in body.effectors]]
        targets = np.where(mask[..., None], targets, hands)
        return as_problems({"start": start, "targets": targets, "target_mask": mask})

    def load_problems(self, arrays: Mapping[str, Array]) -> Problems:
        missing = [k for k in self.problem_keys if k not in arrays]
        if missing:
            raise ValueError(f"problems lack {', '.join(missing)}")
        return as_problems({k: np.asarray(arrays[k]) for k in self.problem_keys})

    def goal_postures(self, body: MuscleArms, problems: Problems) -> Array:
        q, valid = body.hand_ik(problem_arrays(problems)["targets"])
        return np.where(valid.all(axis=1)[:, None], q, np.nan)

    def withheld(self, problems: Problems) -> Problems:
        """Every hand's target at its start: before the cue, each arm holds."""
        arrays = dict(problem_arrays(problems))
        arrays["target_mask"] = np.zeros_like(arrays["target_mask"])
        arrays["targets"] = self.body.forward(arrays["start"])[:, [e.tip for e in self.body.effectors]]
        return as_problems(arrays)

    # -- the goal test ---------------------------------------------------------------

    def reached(self, body: MuscleArms, q: Array, problems: Problems, strict: bool = False) -> Array:
        q = np.asarray(q, dtype=float)
        extra = q.ndim - 2
        hands = body.forward(q)[..., [e.tip for e in body.effectors], :]  # (n, ..., k, 2)
        targets = problem_arrays(problems)["targets"].reshape((len(q),) + (1,) * extra + (self.k, 2))
        near = np.linalg.norm(hands - targets, axis=-1) <= self.config.radius
        mask = problem_arrays(problems)["target_mask"].reshape((len(q),) + (1,) * extra + (self.k,))
        return np.all(near | ~mask, axis=-1) if not strict else np.all(near, axis=-1)

    # -- the input code --------------------------------------------------------------

    def observe(self, body: MuscleArms, state: State, targets: torch.Tensor) -> torch.Tensor:
        """MotorNet's observation per arm, (n, n_inputs), differentiable: target, hand, proprioception."""
        hands = body.hand_tensor(state)
        obs = torch.cat([targets, hands, body.proprioception(state)], dim=-1)  # (n, k, 16)
        return obs.reshape(len(obs), -1)

    def encode_state(self, body: MuscleArms, state: State, problems: Problems) -> Array:
        targets = torch.as_tensor(problem_arrays(problems)["targets"], dtype=torch.float32)
        with torch.no_grad():
            return self.observe(body, state, targets).numpy()

    def encode(self, body: MuscleArms, q: Array, problems: Problems) -> Array:
        """The input with the body at rest at postures q (n, ..., n_joints)."""
        q = np.asarray(q, dtype=float)
        flat = q.reshape(-1, q.shape[-1])
        repeat = len(flat) // len(q)
        arrays = {k: np.repeat(v, repeat, axis=0) for k, v in problem_arrays(problems).items()}
        code = self.encode_state(body, body.initial_state(flat), as_problems(arrays))
        return code.reshape(q.shape[:-1] + (self.n_inputs,))


class RandomReach(MotorNetReach):
    """MotorNet's ``RandomTargetReach``: start postures and targets drawn uniformly over each
    joint's limits (a target is the hand of a second uniform posture); on the bimanual
    body, postures where the arms collide are drawn again."""

    @staticmethod
    def _postures(body: MuscleArms, n: int, rng: np.random.Generator) -> Array:
        lo, hi = body.limits[:, 0], body.limits[:, 1]
        q = lo + (hi - lo) * rng.random((n, body.n_joints))
        for _ in range(1000):
            bad = body.classify(q) >= COLLIDING
            if not bad.any():
                return q
            q[bad] = lo + (hi - lo) * rng.random((int(bad.sum()), body.n_joints))
        raise RuntimeError("could not draw collision-free postures")

    def sample(self, body: MuscleArms, n: int, rng: np.random.Generator) -> Problems:
        start, aim = self._postures(body, n, rng), self._postures(body, n, rng)
        targets = body.forward(aim)[:, [e.tip for e in body.effectors]]
        return self._problems(body, start, targets, self._cues(n, rng))


class CentreOut(MotorNetReach):
    """Centre-out reaching: every hand starts at the centre posture; problem i's cued
    hands reach ``distance`` in direction ``(i mod n_targets) · 360°/n_targets``."""

    config: CentreOutConfig

    def __init__(self, config: CentreOutConfig, body: MuscleArms) -> None:
        super().__init__(config, body)

    def sample(self, body: MuscleArms, n: int, rng: np.random.Generator) -> Problems:
        c = self.config
        centre = np.tile([c.shoulder, c.elbow], body.k)
        start = np.tile(centre, (n, 1))
        angle = 2 * np.pi * (np.arange(n) % c.n_targets) / c.n_targets
        hands = body.forward(start)[:, [e.tip for e in body.effectors]]
        offset = c.distance * np.stack([np.cos(angle), np.sin(angle)], -1)[:, None]
        return self._problems(body, start, hands + offset, self._cues(n, rng))

    def direction(self, problems: Problems) -> Array:
        """Each problem's target direction, degrees (what preferred-direction fits read)."""
        return (
            (np.arange(len(problem_arrays(problems)["start"])) % self.config.n_targets) * 360.0 / self.config.n_targets
        )

"""The arm26 body: callosum's contract checks, and a callosum rollout under a fixed
excitation sequence reproducing MotorNet's ``Effector.step`` driven directly, bit for bit."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from callosum.api import Network, RolloutConfig, as_problems, check_component, is_stateful, n_controls
from callosum.framework.drive.rollout import drive
from callosum_motornet.arms import make_effector

T, N = 60, 5


@pytest.fixture(scope="module")
def body() -> Any:
    return check_component("body", "motornet-arm26")


@pytest.fixture(scope="module")
def task(body: Any) -> Any:
    return check_component("task", "motornet-reach", body="motornet-arm26")


class Replay(Network):
    """A network that outputs a fixed excitation sequence (T, B, 6), one row per step."""

    recurrent = True

    def __init__(self, excitations: torch.Tensor, n_inputs: int) -> None:
        super().__init__({"input": n_inputs, "out": excitations.shape[-1]}, [("input", "out")], 1.0)
        self.excitations = excitations

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(batch, 1, dtype=torch.long)

    def step(self, x: torch.Tensor, state: Any) -> tuple[torch.Tensor, Any, dict[str, torch.Tensor]]:
        t = int(state[0, 0])
        return self.excitations[t], state + 1, {"h": x[:, :1]}


def excitation_sequence(seed: int = 3) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand((T, N, 6), generator=g, dtype=torch.float32)


def starts(body: Any, seed: int = 4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo, hi = body.limits[:, 0], body.limits[:, 1]
    return lo + (hi - lo) * rng.uniform(0.1, 0.9, (N, 2))


def direct(start_deg: np.ndarray, excitations: torch.Tensor) -> list[dict[str, torch.Tensor]]:
    """MotorNet alone: reset at the start postures, then ``Effector.step`` per excitation row."""
    effector = make_effector(0.01)
    effector.reset(options={"joint_state": torch.tensor(np.deg2rad(start_deg), dtype=torch.float32)})
    states = [dict(effector.states)]
    for u in excitations:
        effector.step(u)
        states.append(dict(effector.states))
    return states


def test_the_body_is_stateful(body: Any) -> None:
    assert is_stateful(body) and n_controls(body) == 6 and body.n_joints == 2


def test_a_rollout_reproduces_effector_step_bit_for_bit(body: Any, task: Any) -> None:
    excitations, start = excitation_sequence(), starts(body)
    far = np.full((N, 1, 2), 10.0)  # unreachable: every trajectory runs the whole budget
    problems = as_problems({"start": start, "targets": far, "target_mask": np.ones((N, 1), bool)})
    traj, _ = drive(Replay(excitations, task.n_inputs), body, task, problems, RolloutConfig(max_steps=T))
    expected = np.stack([np.rad2deg(s["joint"][:, :2].double().numpy()) for s in direct(start, excitations)], 1)
    assert traj.postures.shape == expected.shape == (N, T + 1, 2)
    assert np.array_equal(traj.postures, expected)  # bit-identical, every step
    assert np.ptp(traj.postures, axis=1).min() > 1.0  # the arms moved: the comparison is not of rest


def test_the_whole_state_follows_effector_step_bit_for_bit(body: Any) -> None:
    excitations, start = excitation_sequence(5), starts(body, 6)
    state, reference = body.initial_state(start), direct(start, excitations)
    for t, u in enumerate(excitations):
        assert all(torch.equal(state[k], reference[t][k]) for k in ("joint", "muscle", "geometry", "fingertip"))
        state = body.step_state(state, u.numpy())
    assert all(torch.equal(state[k], reference[-1][k]) for k in ("joint", "muscle", "geometry", "fingertip"))


def test_the_exposed_posture_is_the_joint_angles_not_the_state(body: Any) -> None:
    state = body.initial_state(np.array([[30.0, 60.0]]))
    assert state["joint"].shape == (1, 4) and state["muscle"].shape == (1, 7, 6)
    assert np.allclose(body.posture(state), [[30.0, 60.0]], atol=1e-5)


def test_forward_and_hand_ik_agree_with_motornet(body: Any) -> None:
    q = starts(body, 8)
    state = body.initial_state(q)
    hands = body.forward(q)[:, 2]
    assert np.allclose(hands, state["fingertip"].double().numpy(), atol=1e-6)
    back, valid = body.hand_ik(hands[:, None])
    assert valid.all() and np.allclose(back, q, atol=1e-6)

"""The bimanual body: the contract check (its certified continuous check against dense
sampling among it), the mirror, the overlapping workspaces, collisions between the arms,
and each arm stepping as MotorNet's own effector does, bit for bit."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from callosum.api import COLLIDING, SAFE, check_component, n_controls
from callosum_motornet.arms import make_effector


@pytest.fixture(scope="module")
def body() -> Any:
    return check_component("body", "motornet-bimanual-arm26")


def test_two_arms_of_six_muscles(body: Any) -> None:
    assert [e.name for e in body.effectors] == ["left", "right"] and body.n_joints == 4 and n_controls(body) == 12


def test_the_arms_mirror_about_the_midline(body: Any) -> None:
    q = np.array([[40.0, 70.0, 40.0, 70.0]])
    p = body.forward(q)[0]
    left, right = p[:3], p[3:]
    assert np.allclose(left[:, 0], -right[:, 0]) and np.allclose(left[:, 1], right[:, 1])
    assert right[0, 0] == pytest.approx(body.config.shoulder_separation / 2)


def test_the_hands_workspaces_overlap(body: Any) -> None:
    point = np.array([[[0.0, 0.45], [0.0, 0.45]]])  # on the midline, in front
    q, valid = body.hand_ik(point)
    assert valid.all()
    assert np.allclose(body.forward(q)[0, [2, 5]], point[0], atol=1e-9)


def test_crossed_forearms_collide_and_the_sweep_finds_it(body: Any) -> None:
    apart, crossed = np.array([[30.0, 20.0, 30.0, 20.0]]), np.array([[80.0, 100.0, 80.0, 100.0]])
    assert body.classify(apart)[0] == SAFE and body.classify(crossed)[0] == COLLIDING
    wide = np.array([[60.0, 20.0, 60.0, 20.0]])
    path = np.concatenate([apart, crossed])[None]
    _, first, thick = body.polyline_check(path, np.array([2]))
    assert first[0] == 1 and thick[0]
    assert not body.segment_clear(apart, crossed)[0]
    assert body.segment_clear(apart, wide)[0]


def test_each_arm_steps_as_motornet_does_bit_for_bit(body: Any) -> None:
    g = torch.Generator().manual_seed(1)
    u = torch.rand((30, 3, 12), generator=g)
    start = np.array([[30.0, 60.0, 50.0, 40.0], [10.0, 100.0, 90.0, 20.0], [120.0, 10.0, 5.0, 140.0]])
    state = body.initial_state(start)
    for step in u:
        state = body.step_state(state, step.numpy())
    for a, cols in enumerate((slice(0, 6), slice(6, 12))):
        effector = make_effector(0.01)
        effector.reset(
            options={"joint_state": torch.tensor(np.deg2rad(start[:, 2 * a : 2 * a + 2]), dtype=torch.float32)}
        )
        for step in u:
            effector.step(step[:, cols])
        assert torch.equal(state["joint"][3 * a : 3 * a + 3], effector.states["joint"])
        assert torch.equal(state["muscle"][3 * a : 3 * a + 3], effector.states["muscle"])

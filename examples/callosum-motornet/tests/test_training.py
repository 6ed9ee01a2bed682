"""The architecture's contract, the tasks' contracts on both bodies, and learning from the
body's gradient: a few steps of backpropagation through arm26 lower the reaching loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callosum.api import check_component
from callosum_motornet.arm26 import Arm26, Arm26Config
from callosum_motornet.backprop import movement_loss, train_step
from callosum_motornet.gru import GRUBuilder, GRUConfig
from callosum_motornet.reach import CentreOut, CentreOutConfig


@pytest.mark.parametrize("body", ["motornet-arm26", "motornet-bimanual-arm26"])
@pytest.mark.parametrize("task", ["motornet-reach", "motornet-centre-out"])
def test_the_tasks_pass_the_contract_check(task: str, body: str) -> None:
    built = check_component("task", task, {"cued": "mixed"}, body=body)
    assert built.n_inputs == 16 * len(built.input_sides)


def test_the_gru_passes_the_contract_check() -> None:
    check_component("architecture", "motornet-gru", {"hidden": 16}, body="motornet-arm26", task="motornet-centre-out")


def test_centre_out_targets_ring_the_start_hand() -> None:
    body = Arm26(Arm26Config())
    task = CentreOut(CentreOutConfig(), body)
    p = task.sample(body, 16, np.random.default_rng(0))
    offsets = p["targets"][:, 0] - body.forward(p["start"])[:, 2]
    assert np.allclose(np.linalg.norm(offsets, axis=1), 0.1)
    angles = np.rad2deg(np.arctan2(offsets[:, 1], offsets[:, 0])) % 360
    assert np.allclose(angles, task.direction(p) % 360)


def test_backpropagating_through_the_body_lowers_the_loss() -> None:
    torch.manual_seed(0)
    body = Arm26(Arm26Config())
    task = CentreOut(CentreOutConfig(), body)
    net = GRUBuilder(GRUConfig(hidden=16)).build(task.n_inputs, body.n_controls, task, 1.0)
    problems = task.sample(body, 8, np.random.default_rng(0))
    with torch.no_grad():
        before = float(movement_loss(net, body, task, problems, 40))
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-2)
    for _ in range(9):
        train_step(net, optimizer, body, task, problems, 40)
    with torch.no_grad():
        after = float(movement_loss(net, body, task, problems, 40))
    assert after < 0.98 * before

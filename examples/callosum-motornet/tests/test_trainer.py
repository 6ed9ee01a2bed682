"""The trainer a study selects, ``motornet-backprop``: callosum's contract check on both
bodies, what it refuses, that it lowers the reaching loss, and the two studies that use
it validate (studies/bodies/motornet_*.toml, in callosum's tree)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from callosum.api import RunShape, check_component
from callosum.framework.plugins import registry
from callosum.framework.study import load_study
from callosum_motornet.arm26 import Arm26, Arm26Config
from callosum_motornet.backprop import movement_loss
from callosum_motornet.reach import CentreOut, CentreOutConfig
from callosum_motornet.trainer import BackpropConfig, BackpropTrainer

STUDIES = Path(__file__).resolve().parents[3] / "studies" / "bodies"
TINY = {"batches": 2, "batch_size": 4, "steps": 10}


@pytest.mark.parametrize(
    "body, architecture, straight",
    [
        ("motornet-arm26", "motornet-gru", False),
        ("motornet-arm26", "recurrent", True),
        ("motornet-bimanual-arm26", "fully-segregated", True),
    ],
)
def test_the_trainer_passes_the_contract_check(body: str, architecture: str, straight: bool) -> None:
    params = TINY | {"straight_through": straight}
    check_component("trainer", "motornet-backprop", params, body=body, task="motornet-reach", architecture=architecture)


def test_it_refuses_a_kinematic_body() -> None:
    reg = registry()
    body = reg.get("body", "two-arm-planar").build()
    task = reg.get("task", "visual-target").build(None, body)
    net = reg.get("architecture", "recurrent").build().build(task.n_inputs, body.n_joints, task, 1.0)
    reason = BackpropTrainer(BackpropConfig()).unfit(RunShape(task, net, body))
    assert reason is not None and "MotorNet body" in reason


@pytest.mark.parametrize("straight", [False, True])
def test_training_lowers_the_reaching_loss(straight: bool) -> None:
    body = Arm26(Arm26Config())
    task = CentreOut(CentreOutConfig(), body)
    torch.manual_seed(0)
    net = registry().get("architecture", "motornet-gru").build({"hidden": 16}).build(task.n_inputs, 6, task, 1.0)
    probe = task.sample(body, 8, np.random.default_rng(5))
    with torch.no_grad():
        before = float(movement_loss(net, body, task, probe, 40))
    config = BackpropConfig(
        batches=16, batch_size=8, steps=40, lr=1e-2, curve_every=4, straight_through=straight, problems="task"
    )
    metrics = BackpropTrainer(config).train(net, body, task, seed=0)
    with torch.no_grad():
        after = float(movement_loss(net, body, task, probe, 40))
    assert after < 0.98 * before
    assert [m[1] for m in metrics if m[0] == "train_loss"] == [0, 1, 2, 3]
    assert ("train_movements", 0, 128.0) in metrics


@pytest.mark.parametrize("name", ["motornet_arm26", "motornet_bimanual"])
def test_the_studies_validate(name: str) -> None:
    study = load_study(STUDIES / f"{name}.toml")
    assert study.runs and all(r.trainer is not None and r.planner is None and r.training is None for r in study.runs)
    assert {r.seed for r in study.runs} == {0, 1, 2}

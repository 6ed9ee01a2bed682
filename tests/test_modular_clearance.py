"""The ``modular`` net's clearance-trained avoidance module (``clearance_weight``): at
weight 0 the net and its training are the old ones exactly; above 0 a danger readout
(``avoid->danger``) feeds the gate (``danger->gate``), each new pathway lesions cleanly,
the auxiliary loss reaches only the avoidance module's path, and on a small problem
the readout learns the body's clearance."""

from __future__ import annotations

import numpy as np
import torch

from callosum.framework.configs import TrainingConfig
from callosum.framework.capabilities import AuxiliaryNetwork
from callosum.framework.learn import auxiliary
from callosum.framework.learn.datasets import teacher_dataset
from callosum.framework.learn.training import train_pairs
from callosum.framework.plugins import registry
from callosum.plugins.architectures.layered import danger_signal

OLD_BLOCKS = ["input->goal", "goal->goal_out", "input->goal_out", "input->avoid", "avoid->avoid_out"]
OLD_BLOCKS += ["input->gate_h", "gate_h->gate"]


def modular(n_inputs: int = 8, **params):
    torch.manual_seed(0)
    return registry().get("architecture", "modular").build(params).build(n_inputs, 4, None, 1.0)


def test_weight_zero_is_the_old_net(body):
    old = modular(frozen_goal=False)
    assert list(old.blocks) == OLD_BLOCKS and old.n_parameters() == 693 and "danger" not in old.sizes
    assert old.auxiliary_targets(body, np.zeros((3, 4))) is None  # the training adds nothing
    assert list(modular(frozen_goal=False, clearance_weight=0.0, danger_to_gate=False).state_dict()) == list(
        old.state_dict()
    )
    x = torch.randn(5, 8)
    with torch.no_grad():
        assert list(old.step(x)[2]) == ["goal", "avoid", "gate_h", "gate"]


def test_clearance_net_appends_its_readout_and_starts_from_the_same_weights():
    old, new = modular(frozen_goal=False), modular(frozen_goal=False, clearance_weight=1.0)
    assert list(new.blocks) == [*OLD_BLOCKS, "avoid->danger", "danger->gate"]
    assert new.n_parameters() == 693 + 36 + 1 + 1 and isinstance(new, AuxiliaryNetwork)
    shared = new.state_dict()
    for key, value in old.state_dict().items():
        torch.testing.assert_close(shared[key], value)  # every shared parameter, initially equal
    assert modular(clearance_weight=1.0).n_parameters() == 709 + 38  # the frozen-goal net
    assert "danger->gate" not in modular(clearance_weight=1.0, danger_to_gate=False).blocks


def test_danger_pathways_lesion_cleanly():
    net = modular(frozen_goal=False, clearance_weight=1.0)
    x = torch.randn(32, 8)
    with torch.no_grad():
        net.block("danger", "gate").weight.fill_(3.0)
        out, _, hidden = net.step(x)
        d, g = hidden["danger"], hidden["gate"]
        assert d.shape == (32, 1) and ((d > 0) & (d < 1)).all()
        gate_alone = torch.sigmoid(net.into("gate", {"gate_h": hidden["gate_h"]}))
        torch.testing.assert_close(g, torch.sigmoid(torch.logit(gate_alone) + 3.0 * d), rtol=1e-4, atol=1e-5)
        net.lesion("danger->gate")  # the gate back on its own hidden layer
        torch.testing.assert_close(net.step(x)[2]["gate"], gate_alone)
        net.lesion("avoid->danger")  # the readout carries nothing: σ(bias) everywhere
        assert net.step(x)[2]["danger"].std() == 0
        net.lesion("avoid->avoid_out")
        goal = net.into("goal_out", {"input": x, "goal": hidden["goal"]})
        torch.testing.assert_close(net(x), (1 - gate_alone) * goal)


def test_auxiliary_loss_trains_only_the_avoidance_path_and_skips_rows_without_targets():
    net = modular(frozen_goal=False, clearance_weight=0.5)
    x, targets = torch.randn(10, 8), torch.rand(6, 1)
    loss = auxiliary.auxiliary_loss(net, targets, x, torch.arange(10))  # rows 6-9 have no target
    with torch.no_grad():
        avoid = torch.sigmoid(net.into("avoid", {"input": x[:6]}))
        danger = torch.sigmoid(net.into("danger", {"avoid": avoid}))
    torch.testing.assert_close(loss, 0.5 * ((danger - targets) ** 2).mean())
    loss.backward()
    touched = {name for name, p in net.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}
    assert touched == {"blocks.input->avoid.weight", "blocks.avoid->danger.weight", "biases.avoid", "biases.danger"}
    assert float(auxiliary.auxiliary_loss(net, targets, x, torch.arange(7, 10))) == 0.0


def test_danger_signal():
    np.testing.assert_allclose(danger_signal(np.array([0.0, 1 / 3, -0.1, 1.0]), 1 / 3), [1, np.e**-1, 1, np.e**-3])


def test_the_readout_learns_clearance_on_a_small_problem(body, task, tmp_path):
    """300 nf1 trajectories, 5 epochs: the danger readout tracks clearance on postures
    it was not trained on (fresh start postures). (The epoch kept is the one with the
    best movement validation loss, so the readout is measured as the study keeps it.)"""
    dataset = teacher_dataset(body, task, registry().get("planner", "nf1").build({}), 300, seed=11)
    cfg = TrainingConfig(trajectories=300, epochs=5, patience=5, goal_samples=2, lr=0.03, batch_size=64)
    params = {"frozen_goal": False, "clearance_weight": 1.0, "gate": 4, "goal_hidden": 4}
    torch.manual_seed(1)
    net = registry().get("architecture", "modular").build(params).build(task.n_inputs, 4, task, 80.0)
    train_pairs(net, dataset, cfg, tmp_path / "c.pt", seed=0)
    targets = auxiliary.auxiliary_targets(net, dataset, cfg, 0)
    assert targets is not None and targets.shape == (len(auxiliary.sample_postures(dataset, cfg, 0)), 1)
    problems = task.sample(body, 300, np.random.default_rng(5))
    q = problems["start"]
    x = torch.from_numpy(task.encode(body, q, problems).astype(np.float32))
    with torch.no_grad():
        danger = net.step(x)[2]["danger"][:, 0].numpy()
    r = np.corrcoef(danger, body.clearance(q))[0, 1]
    assert r < -0.6, r  # the readout falls as the arms part

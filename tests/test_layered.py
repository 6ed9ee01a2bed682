"""``layered`` (frozen base + top network) and ``modular`` (goal and avoidance modules
weighed by a gate): wiring, what each lesion removes, the frozen base loaded from the
trained-network cache and left untouched by training, and the ``gate-clearance`` probe."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from callosum.framework.configs import TrainingConfig
from callosum.framework.learn.datasets import teacher_dataset
from callosum.framework.learn.loop import make_optimizer
from callosum.framework.learn.training import train_pairs
from callosum.framework.probes import RunShape
from callosum.framework.learn.trained import trained_network
from callosum.framework.study import parse_study
from callosum.plugins.architectures.layered import BaseRun, base_spec
from callosum.plugins.probes.gate_clearance import gate_and_clearance
from helpers import build

TINY_BASE = {
    "planner": {"name": "straight-line"},
    "architecture": {"name": "feedforward", "hidden": [3, 3]},
    "training": {"trajectories": 40, "epochs": 2, "goal_samples": 2},
    "seed": 3,
}


def layered(**params):
    torch.manual_seed(0)
    return build("architecture", "layered", params).build(8, 4, None, 1.0)


def modular(**params):
    torch.manual_seed(0)
    return build("architecture", "modular", params).build(8, 4, None, 1.0)


def test_layered_blocks_parameters_and_output():
    net = layered()
    assert set(net.blocks) == {"input->t1", "base->t1", "input->t2", "base->t2", "t1->t2", "t1->out", "t2->out"}
    assert net.n_parameters() == 712  # about the Fig. 6 net's 708
    trained = [p for p in net.parameters() if p.requires_grad]
    assert sum(p.numel() for p in trained) == 552 and all(not p.requires_grad for p in net.base.parameters())
    x = torch.randn(6, 8)
    out, state, hidden = net.step(x)
    assert out.shape == (6, 4) and state is None
    assert list(hidden) == ["base_h1", "base_h2", "t1", "t2"] and hidden["t1"].shape == (6, 12)
    # no optimiser sees the base or the zero output bias
    optimised = {id(p) for group in make_optimizer(net, TrainingConfig()).param_groups for p in group["params"]}
    assert not optimised & {id(p) for p in net.base.parameters()}


def test_lesioning_the_top_layer_leaves_the_base_alone():
    net = layered()
    x = torch.randn(32, 8)
    with torch.no_grad():
        base = net.base.degrees(net.base.step(x, None)[0]) / net.output_scale
        assert (net(x) - base).abs().max() > 1e-3  # the top layer corrects the base
        net.lesion("t1->out"), net.lesion("t2->out")
        torch.testing.assert_close(net(x), base)


def test_modular_mixes_its_modules_by_the_gate():
    net = modular()
    assert set(net.blocks) == {"input->avoid", "avoid->avoid_out", "input->gate_h", "gate_h->gate"}
    assert net.n_parameters() == 709
    x = torch.randn(16, 8)
    with torch.no_grad():
        out, _, hidden = net.step(x)
        g = hidden["gate"]
        assert g.shape == (16, 1) and ((g > 0) & (g < 1)).all()
        goal = net.base.degrees(net.base.step(x, None)[0]) / net.output_scale
        avoid = net.blocks["avoid->avoid_out"](hidden["avoid"])
        torch.testing.assert_close(out, (1 - g) * goal + g * avoid)
        net.lesion("avoid->avoid_out")  # the avoidance module silenced: only the goal's share is left
        torch.testing.assert_close(net(x), (1 - g) * goal)
    joint = modular(frozen_goal=False)
    assert joint.base is None and {"input->goal", "goal->goal_out", "input->goal_out"} <= set(joint.blocks)
    assert joint.n_parameters() == 693 and all(
        p.requires_grad for n, p in joint.named_parameters() if not n.endswith("avoid_out")
    )


def test_base_runs_resolve_like_a_study_run():
    """A base names the same cache entry as the same tables run in a study."""
    study = parse_study(
        """
name = "b"
[[runs]]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "straight-line" }
architecture = { name = "feedforward", hidden = [3, 3] }
training = { trajectories = 40, epochs = 2, goal_samples = 2 }
seed = 3
""",
        "b.toml",
    )
    spec = base_spec(BaseRun(**TINY_BASE))
    strip = lambda d: {k: v for k, v in d.items() if k != "evaluation"}  # noqa: E731
    assert strip(spec.resolved()) == strip(study.runs[0].resolved())
    assert spec.code == study.runs[0].code and spec.code  # the same code ids: one network cache entry
    with pytest.raises(ValueError, match="feedforward"):
        BaseRun(architecture={"name": "recurrent"})
    with pytest.raises(ValueError):
        BaseRun(planner={"name": "nf1", "etta": 1.0})


@pytest.mark.parametrize(
    "name, params", [("layered", {"base": TINY_BASE}), ("modular", {"goal": TINY_BASE, "avoid": 6, "gate": 3})]
)
def test_training_loads_the_frozen_base_from_the_cache_and_leaves_it(body, task, tmp_path, name, params):
    torch.manual_seed(0)
    net = build("architecture", name, params).build(8, 4, task, 80.0)
    spec = base_spec(BaseRun(**TINY_BASE))
    base, _ = trained_network(spec, body, task, tmp_path)  # the base run's own trained net
    untrained = {k: v.clone() for k, v in net.base.state_dict().items()}
    dataset = teacher_dataset(body, task, build("planner", "nf1"), 30, seed=2)
    top = {k: v.clone() for k, v in net.blocks.state_dict().items()}
    train_pairs(net, dataset, TrainingConfig(epochs=2, goal_samples=2, batch_size=256), tmp_path / "c.pt", seed=0)
    for key, value in base.state_dict().items():
        torch.testing.assert_close(net.base.state_dict()[key], value)  # the trained base, unchanged
    assert any(not torch.equal(untrained[k], v) for k, v in net.base.state_dict().items() if k != "output_scale")
    assert any(not torch.equal(top[k], v) for k, v in net.blocks.state_dict().items())  # the top learned
    fresh = build("architecture", name, params).build(8, 4, task, 80.0)
    fresh.load_state_dict(net.state_dict())  # a saved state holds the base: nothing to load again
    fresh.train()
    torch.testing.assert_close(fresh(torch.ones(2, 8)), net(torch.ones(2, 8)))


def test_gate_clearance_pairs_each_response_with_its_posture(body):
    rng = np.random.default_rng(0)
    postures = np.full((2, 5, 4), np.nan)
    postures[0, :4] = rng.uniform(-60, 60, (4, 4))
    postures[1, :2] = rng.uniform(-60, 60, (2, 4))
    onset = 3
    activity = np.full((2, onset + 4, 2), np.nan)
    activity[:, :onset] = 0.5  # settle steps: not movement
    activity[0, onset : onset + 4, 1] = [0.1, 0.2, 0.3, 0.4]
    activity[1, onset : onset + 1, 1] = [0.9]  # one response, two postures: the last has none
    units = SimpleNamespace(layer=np.array(["avoid", "gate"]))
    rec = SimpleNamespace(activity=activity, onset=onset, postures=postures, lengths=np.array([4, 2]), units=units)
    gate, clear, trial = gate_and_clearance(body, rec, "gate")
    np.testing.assert_allclose(gate, [0.1, 0.2, 0.3, 0.4, 0.9])
    np.testing.assert_allclose(clear, body.clearance(np.concatenate([postures[0, :4], postures[1, :1]])))
    np.testing.assert_array_equal(trial, [0, 0, 0, 0, 1])


def test_gate_clearance_fits_gated_nets_only(task):
    probe = build("probe", "gate-clearance")
    assert probe.unfit(RunShape(task, modular())) is None
    ff = build("architecture", "feedforward").build(8, 4, task, 1.0)
    assert "no hidden layer 'gate'" in probe.unfit(RunShape(task, ff))

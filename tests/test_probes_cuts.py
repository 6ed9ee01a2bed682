"""The lesion probe's cuts on networks whose answer is known: zeroing is the network's own
lesion, a clamp to the very activity the pathway carries changes nothing, joined blocks
are cut together, and a trial folds when every joint's angle falls."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from callosum.plugins.architectures.feedforward import FeedForward
from callosum.plugins.probes import cuts
from test_probes import P2P, HandNet, context, run_probe


def net(seed: int = 0) -> FeedForward:
    torch.manual_seed(seed)
    return FeedForward(8, 4, (16, 16), 1.0)


def h1_of(model: FeedForward, x: torch.Tensor) -> torch.Tensor:
    return model.step(x, None)[2]["h1"]


def test_a_full_zero_cut_is_the_networks_own_lesion():
    a, b = net(), net()
    a.lesion("h1->h2")
    cuts.cut_target(b, "h1->h2", 1.0, torch.randperm(b.block("h1", "h2").weight.numel()), None)
    x = torch.randn(6, 8)
    assert torch.equal(a(x), b(x))


def test_a_clamp_to_the_activity_the_pathway_carries_changes_nothing():
    x0 = torch.randn(1, 8)
    intact, clamped = net(), net()
    values = {"h1": h1_of(intact, x0)[0].detach()}
    cuts.cut_target(clamped, "h1->h2", 1.0, torch.arange(clamped.block("h1", "h2").weight.numel()), values)
    assert not clamped.block("h1", "h2").weight.any()
    assert torch.allclose(clamped(x0), intact(x0), atol=1e-6)
    x1 = torch.randn(5, 8)  # elsewhere h2 sees h1 frozen at its x0 activity
    assert not torch.allclose(clamped(x1), intact(x1), atol=1e-3)
    silenced = net()
    cuts.silence_units(silenced, [("h1", i) for i in range(silenced.sizes["h1"])], values)
    assert torch.allclose(silenced(x0), intact(x0), atol=1e-6)


def test_joined_blocks_share_one_lesion_order():
    model = net()
    sizes = [model.block("h1", "h2").weight.numel(), model.block("h2", "out").weight.numel()]
    order = torch.arange(sum(sizes))  # the first block's weights first
    cuts.cut_target(model, "h1->h2+h2->out", sizes[0] / sum(sizes), order, None)
    assert not model.block("h1", "h2").weight.any() and model.block("h2", "out").weight.all()
    cuts.cut_target(model, "h1->h2+h2->out", 1.0, order, None)
    assert not model.block("h2", "out").weight.any()
    assert cuts.blocks_of("left->right+right->left") == ["left->right", "right->left"]


def test_folded_means_every_joint_angle_fell():
    moved = np.array([[-1.0, -2.0, -0.5, -3.0], [-1.0, 2.0, -1.0, -1.0], [0.0, -1.0, -1.0, -1.0]])
    assert cuts.folded(moved).tolist() == [True, False, False]


def test_resting_and_mean_values_of_a_layer(tmp_path):
    """Units equal to input 0 and to 0.25: at rest (target withheld, start posture) the
    mean over problems of the start code; over a still trial, the same."""
    still = HandNet(8, lambda x: np.stack([x[:, 0], np.full(len(x), 0.25)], -1), 2, lambda x: np.zeros((len(x), 4)))
    ctx = context(still, tmp_path, P2P)
    problems = ctx.problems(12)
    start_code = (problems["start"][:, 0] - 100.0) / 80.0
    for cut in ("rest", "mean"):
        values = cuts.layer_values(ctx, problems, cut)["h"].numpy()
        assert values == pytest.approx([start_code.mean(), 0.25], abs=1e-6)


def test_the_lesion_probe_clamps_and_counts_folds(tmp_path):
    """A net that moves every joint down unless its unit says stop: cutting the unit's
    pathway to zero folds every trial; clamping it to its (constant) activity folds none."""
    stop = HandNet(8, lambda x: np.full((len(x), 1), 1.0), 1, lambda x: np.full((len(x), 4), -1.0))

    class Gate(HandNet):
        def step(self, x, state):
            out, state, hidden = super().step(x, state)
            return out * (1.0 - self.into("out", hidden)), state, hidden

    gated = Gate(8, stop.units, 1, stop.move)
    with torch.no_grad():
        gated.block("h", "out").weight.fill_(1.0)  # each output unit gets 1 × 1: stop
    ctx = context(gated, tmp_path, P2P, max_steps=20)
    frames = {
        cut: run_probe("lesion", ctx, blocks=["h->out"], fractions=[0.0, 1.0], n=8, draws=1, cut=cut, figures=False)[0]
        for cut in ("zero", "rest")
    }
    fold = {cut: pd_value(f, "folded", 1) for cut, f in frames.items()}
    assert fold == {"zero": 1.0, "rest": 0.0}
    assert pd_value(frames["zero"], "folded", 0) == 0.0


def pd_value(frame: pd.DataFrame, name: str, step: int) -> float:
    return float(frame[(frame["name"] == name) & (frame["step"] == step)]["value"].iloc[0])

"""A rollout steps only the rows still moving (issue 31), with every trajectory, hidden
activity and final state the same bits as stepping every row to the end."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callosum.framework.configs import RolloutConfig
from callosum.framework.drive import rollout
from callosum.framework.drive.rollout import drive_from
from helpers import build


class Counting(torch.nn.Module):
    """A network that records the batch of every step it is asked for."""

    def __init__(self, net) -> None:
        super().__init__()
        self.net, self.recurrent, self.batches = net, net.recurrent, []

    def initial_state(self, n):
        return self.net.initial_state(n)

    def step(self, x, state):
        self.batches.append(len(x))
        return self.net.step(x, state)

    def degrees(self, out):
        return self.net.degrees(out)


def networks(task):
    """A feedforward and a recurrent net of random weights that move the arms (outputs
    scaled up so that few stop at once): trajectories end at every step count."""
    torch.manual_seed(0)
    ff = build("architecture", "feedforward").build(task.n_inputs, 4, task, 6.0)
    rnn = build("architecture", "recurrent").build(task.n_inputs, 4, task, 6.0)
    return {"feedforward": ff, "recurrent": rnn}


def both_ways(net, body, task, problems, monkeypatch, **kw):
    """(working set, every row) rollouts of ``net``: the second with a block so large
    that every row is the batch's own tail and the set never shrinks."""
    shrinking = Counting(net)
    first = drive_from(shrinking, body, task, problems, **kw)
    with monkeypatch.context() as m:
        m.setattr(rollout._Working, "BLOCK", 10**9)
        whole = Counting(net)
        second = drive_from(whole, body, task, problems, **kw)
    assert set(whole.batches) == {len(problems["start"])}
    return first, second, shrinking.batches


@pytest.mark.parametrize("kind", ["feedforward", "recurrent"])
@pytest.mark.parametrize("n", [1001, 1024])
def test_the_working_set_gives_every_row_the_bits_of_the_whole_batch(body, task, kind, n, monkeypatch) -> None:
    net = networks(task)[kind]
    problems = task.sample(body, n, np.random.default_rng(7))
    budget = np.random.default_rng(8).integers(5, 300, n)
    kw = dict(cfg=RolloutConfig(max_steps=300), keep_hidden=7, settle=3 if net.recurrent else 0, budget=budget)
    (a, hid_a, fin_a), (b, hid_b, fin_b), batches = both_ways(net, body, task, problems, monkeypatch, **kw)
    assert len(set(a.lengths.tolist())) > 50  # trajectories end all along the budget
    assert min(batches) < n // 8 and all(k % 64 == n % 64 for k in batches)  # it shrank, in whole blocks
    np.testing.assert_array_equal(a.lengths, b.lengths)
    np.testing.assert_array_equal(a.postures, b.postures)
    assert hid_a.keys() == hid_b.keys() and hid_a
    for layer in hid_a:
        np.testing.assert_array_equal(hid_a[layer], hid_b[layer])
    if net.recurrent:
        assert torch.equal(fin_a, fin_b)
    else:
        assert fin_a is None and fin_b is None


def test_a_strict_rollout_from_a_given_state_shrinks_alike(body, monkeypatch) -> None:
    """The strict rule's holding (self-touching), and a state carried in from a previous
    movement, through the same working set."""
    task = build("task", "self-touching")
    net = networks(task)["recurrent"]
    problems = task.sample(body, 700, np.random.default_rng(9))
    state = torch.rand(700, net.n_hidden)
    kw = dict(cfg=RolloutConfig(max_steps=200), state=state, strict=True)
    (a, _, fin_a), (b, _, fin_b), batches = both_ways(net, body, task, problems, monkeypatch, **kw)
    assert min(batches) < 700
    np.testing.assert_array_equal(a.postures, b.postures)
    np.testing.assert_array_equal(a.lengths, b.lengths)
    assert torch.equal(fin_a, fin_b)

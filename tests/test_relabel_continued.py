"""A relabelling round's new sequences (``relabel.continued``), built by placing every
sample at its place, against the way they were first built: the planner's trajectories
flattened by ``trajectory_samples`` and merged behind each network prefix by a sort.
Same samples, same bits, same dtypes."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.framework.drive.trajectories import Trajectories
from callosum.framework.learn import relabel
from callosum.framework.learn.datasets import trajectory_samples
from callosum.framework.learn.relabel import Branches, continued


def merged_by_sort(branches: Branches, plan: Trajectories, good: np.ndarray, target: str):
    """The first construction: samples of the reached continuations, then a lexsort."""
    prefix_q, branch = branches.prefix[good], branches.branch[good]
    on = trajectory_samples(plan.subset(good), np.zeros(int(good.sum()), dtype=np.int64), 0)
    before = np.arange(prefix_q.shape[1])[None, :] < branch[:, None]
    seq_of = np.concatenate([np.nonzero(before)[0], on["trajectory"]])
    part = np.concatenate([np.zeros(int(before.sum()), dtype=np.int64), np.ones(len(on["trajectory"]), dtype=np.int64)])
    order = np.lexsort((part, seq_of))
    posture = np.concatenate([prefix_q[before], on["posture"]])[order]
    teacher = np.concatenate([np.zeros((int(before.sum()), prefix_q.shape[-1])), on[target]])[order]
    return posture, teacher, part[order].astype(bool), np.bincount(seq_of, minlength=len(branch))


def case(rng: np.random.Generator, n: int = 40, width: int = 25, joints: int = 3):
    lengths = rng.integers(1, width + 1, n)
    lengths[0] = width  # a trajectory that fills the padded width
    postures = np.full((n, width, joints), np.nan)
    targets = np.full_like(postures, np.nan)
    for i, length in enumerate(lengths):
        postures[i, :length] = rng.normal(size=(length, joints)) * 30
        targets[i, :length] = rng.normal(size=(length, joints)) * 30
    branch = rng.integers(1, 9, n)
    prefix = np.full((n, int(branch.max()), joints), np.nan)
    for i, b in enumerate(branch):
        prefix[i, :b] = rng.normal(size=(b, joints)) * 30
    problems = {"goal": rng.normal(size=(n, joints)), "start": prefix[:, 0]}
    branches = Branches(problems, prefix, branch, problems)  # type: ignore[arg-type]
    return branches, Trajectories(postures, lengths, 400, targets)


@pytest.mark.parametrize("target", ["delta", "gradient"])
def test_continued_sequences_are_the_sorted_merge_bit_for_bit(monkeypatch, target):
    rng = np.random.default_rng(3)
    branches, plan = case(rng)
    good = rng.random(len(plan)) < 0.7
    good[0] = True

    class Scored:
        outcome = np.where(good, "reached", "colliding")

    monkeypatch.setattr(relabel, "score", lambda *a, **k: Scored)
    new = continued(branches, plan, None, None, strict=False, target=target)  # type: ignore[arg-type]
    assert new is not None
    posture, teacher, scored, lengths = merged_by_sort(branches, plan, good, target)
    for ours, theirs in ((new.posture, posture), (new.target, teacher), (new.scored, scored), (new.lengths, lengths)):
        assert ours.dtype == theirs.dtype and ours.shape == theirs.shape
        assert np.array_equal(ours, theirs, equal_nan=True)
    assert np.array_equal(new.problems["goal"], branches.problems["goal"][good])


def test_no_reached_continuation_gives_none(monkeypatch):
    branches, plan = case(np.random.default_rng(4))

    class Scored:
        outcome = np.full(len(plan), "colliding")

    monkeypatch.setattr(relabel, "score", lambda *a, **k: Scored)
    assert continued(branches, plan, None, None, strict=False, target="delta") is None  # type: ignore[arg-type]

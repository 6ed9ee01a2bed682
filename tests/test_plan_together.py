"""A relabelling round's planner calls (``plan_together``): every batch gets the
trajectories its own call would give, every problem is planned once, and the problems
of all batches that share a goal are planned in one call (so nf1 grows one wavefront)."""

from __future__ import annotations

import numpy as np

from callosum.framework.contracts import as_problems
from callosum.framework.drive.trajectories import Trajectories
from callosum.framework.learn import ensemble_relabel
from callosum.framework.learn.ensemble_relabel import goal_labels, plan_together


class Recording:
    """A planner whose trajectory of a problem is made from that problem alone (its
    length and postures from its start and goal), recording every call's problems."""

    def __init__(self) -> None:
        self.calls: list[dict[str, np.ndarray]] = []

    def plan(self, body, task, problems, progress=None) -> Trajectories:
        self.calls.append({k: np.asarray(v) for k, v in problems.items()})
        start, goal = problems["start"], problems["goal"]
        lengths = 1 + (np.abs(start[:, 0] * 7 + goal[:, 0] * 3).astype(int) % 9)
        width = int(lengths.max())
        steps = np.arange(width)[None, :, None]
        postures = np.where(steps < lengths[:, None, None], start[:, None, :] + 0.5 * steps * goal[:, None, :], np.nan)
        return Trajectories(postures, lengths, 50, postures + 1.0)


def batches_sharing_goals(rng: np.random.Generator, n_goals: int = 60, sizes=(40, 35, 50)) -> list[dict]:
    goals = rng.normal(size=(n_goals, 4)).round(2)
    out = []
    for size in sizes:
        pick = rng.choice(n_goals, size=size, replace=False)  # a batch never repeats a goal, as a seed's round
        out.append({"start": rng.normal(size=(size, 4)).round(2), "goal": goals[pick]})
    return out


def test_each_batch_gets_what_its_own_call_gives(monkeypatch) -> None:
    monkeypatch.setattr(ensemble_relabel, "PLAN_CHUNK", 16)
    batches = batches_sharing_goals(np.random.default_rng(0))
    planner = Recording()
    together = list(plan_together(planner, None, None, [as_problems(b) for b in batches]))
    for got, batch in zip(together, batches, strict=True):
        alone = Recording().plan(None, None, batch)
        np.testing.assert_array_equal(got.lengths, alone.lengths)
        for field in ("postures", "targets"):
            a, b = getattr(got, field), getattr(alone, field)
            width = max(a.shape[1], b.shape[1])
            pad = lambda x: np.pad(x, ((0, 0), (0, width - x.shape[1]), (0, 0)), constant_values=np.nan)  # noqa: E731
            np.testing.assert_array_equal(pad(a), pad(b), err_msg=field)
        assert np.all(np.broadcast_to(got.budget, got.lengths.shape) == 50)


def test_problems_that_share_a_goal_are_planned_in_one_call(monkeypatch) -> None:
    monkeypatch.setattr(ensemble_relabel, "PLAN_CHUNK", 16)
    batches = batches_sharing_goals(np.random.default_rng(1))
    planner = Recording()
    list(plan_together(planner, None, None, [as_problems(b) for b in batches]))
    planned = np.concatenate([c["start"] for c in planner.calls])
    everything = np.concatenate([b["start"] for b in batches])
    assert sorted(map(tuple, planned)) == sorted(map(tuple, everything))  # each problem once
    calls_of_goal: dict[tuple, set[int]] = {}
    for i, call in enumerate(planner.calls):
        for goal in map(tuple, call["goal"]):
            calls_of_goal.setdefault(goal, set()).add(i)
    assert all(len(calls) == 1 for calls in calls_of_goal.values())
    assert max(len(c["start"]) for c in planner.calls) <= 16
    assert sum(len(c["start"]) for c in planner.calls) / len(planner.calls) > 8  # calls filled, not one group each


def test_a_batch_without_problems_gets_no_trajectories() -> None:
    batches = batches_sharing_goals(np.random.default_rng(2), sizes=(0, 12, 0))
    got = list(plan_together(Recording(), None, None, [as_problems(b) for b in batches]))
    assert [len(t) for t in got] == [0, 12, 0]
    assert got[0].postures.shape[2] == 4 and got[0].targets is not None


def test_goal_labels_name_each_goals_first_problem() -> None:
    goal = np.array([[0.0, 1], [2, 3], [0, 1], [2, 3], [4, 5]])
    labels = goal_labels({"start": np.zeros((5, 4)), "goal": goal, "kind": np.array([1, 1, 1, 2, 1])})
    assert labels.tolist() == [0, 1, 0, 3, 4]  # a field besides the goal tells problems apart too
    assert goal_labels({"start": np.zeros((3, 4))}).tolist() == [0, 1, 2]

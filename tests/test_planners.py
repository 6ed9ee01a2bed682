"""Planners: nf1 reaches every hard goal without collisions; straight-line is the baseline."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.framework.drive.scoring import score
from callosum.plugins.two_arm_planar.planners.nf1 import NF1Config, NF1Planner
from callosum.plugins.two_arm_planar.planners.nf1_one_arm import NF1OneArmPlanner
from callosum.plugins.two_arm_planar.planners.straight_line import StraightLineConfig, StraightLinePlanner
from helpers import two_arm


@pytest.fixture(scope="module")
def nf1_result(body, task, hard_problems):
    traj = NF1Planner(NF1Config()).plan(body, task, hard_problems)
    return traj, score(body, task, hard_problems, traj)


def test_nf1_reaches_every_goal_without_collision(nf1_result):
    traj, scores = nf1_result
    assert (scores.outcome == "reached").all()
    assert (scores.min_clearance > 1e-12).all()


def test_nf1_paths_are_exactly_collision_free_when_densely_resampled(body, nf1_result):
    traj, _ = nf1_result
    for i in range(0, len(traj), 37):  # a spread of trajectories, resampled at 0.05°
        q = traj.postures[i, : traj.lengths[i]]
        steps = np.linspace(0, 1, 21)[:, None, None]
        dense = (q[:-1] + steps * (q[1:] - q[:-1])).reshape(-1, 4)
        assert body.clearance(dense).min() > 0


def test_nf1_step_rule(nf1_result, hard_problems):
    traj, _ = nf1_result
    for i in range(0, len(traj), 29):
        q = traj.postures[i, : traj.lengths[i]]
        p = traj.targets[i, : traj.lengths[i]]
        steps = np.linalg.norm(np.diff(q, axis=0), axis=1)
        assert np.all(steps <= 1.0 + 1e-9)
        # every step heads for the current intermediate point p: q' = q + η (p − q)/|p − q| or p
        d = p[:-1] - q[:-1]
        dist = np.linalg.norm(d, axis=1, keepdims=True)
        expected = np.where(dist > 1.0, q[:-1] + d / dist, p[:-1])
        np.testing.assert_allclose(q[1:], expected, atol=1e-9)
        np.testing.assert_array_equal(q[-1], hard_problems["goal"][i])
        np.testing.assert_array_equal(p[-1], hard_problems["goal"][i])


def test_nf1_is_deterministic(body, task, hard_problems):
    sub = {k: v[:20] for k, v in hard_problems.items()}
    a = NF1Planner(NF1Config()).plan(body, task, sub)
    b = NF1Planner(NF1Config(chunk=7)).plan(body, task, sub)
    np.testing.assert_array_equal(a.lengths, b.lengths)
    np.testing.assert_array_equal(np.nan_to_num(a.postures), np.nan_to_num(b.postures))


def test_nf1_smoothing_beats_the_cell_path(body, task):
    # Straight arms ahead to a mirrored lean: free space all the way, so the smoothed
    # path is the straight line (one direction), not a staircase over cells.
    problems = {"start": np.array([[90, 180, 90, 180.0]]), "goal": np.array([[120, 150, 120, 150.0]])}
    traj = NF1Planner(NF1Config()).plan(body, task, problems)
    q = traj.postures[0, : traj.lengths[0]]
    assert traj.lengths[0] == int(np.ceil(np.linalg.norm(q[-1] - q[0]))) + 1
    dirs = np.diff(q, axis=0)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    assert np.allclose(dirs, dirs[0])


def test_straight_line_collides_often(body, task, hard_problems):
    traj = StraightLinePlanner(StraightLineConfig()).plan(body, task, hard_problems)
    rates = score(body, task, hard_problems, traj).rates()
    assert 0.2 < rates["colliding"] < 0.5
    assert rates["thick contact"] > rates["colliding"]
    assert rates["colliding"] + rates["reached"] == pytest.approx(1.0)


@pytest.fixture(scope="module")
def one_arm_result(body):
    """nf1 and nf1-one-arm on the same 300 visual-target tasks (one or two targets)."""
    from callosum.plugins.tasks.visual_target import VisualTarget, VisualTargetConfig

    visual = VisualTarget(VisualTargetConfig(targets="one-or-two"), two_arm())
    problems = visual.sample(body, 300, np.random.default_rng(5))
    nf1 = NF1Planner(NF1Config()).plan(body, visual, problems)
    one_arm = NF1OneArmPlanner(NF1Config()).plan(body, visual, problems)
    return visual, problems, nf1, one_arm


def _assert_same_plans(a, b):
    """The same postures and targets, NaN padding of any width aside."""
    np.testing.assert_array_equal(a.lengths, b.lengths)
    width = int(a.lengths.max())
    for x, y in ((a.postures, b.postures), (a.targets, b.targets)):
        np.testing.assert_array_equal(x[:, :width], y[:, :width])


def _idle_moves(problems, traj):
    """Per task: whether any joint whose goal is its start leaves it on the way."""
    idle = ~np.repeat(problems["target_mask"], 2, axis=1)
    moved = np.abs(np.nan_to_num(traj.postures - problems["start"][:, None, :])) > 0
    return (moved & idle[:, None, :]).any(axis=(1, 2))


def test_one_arm_planner_holds_the_idle_arm_and_still_reaches_every_goal(body, one_arm_result):
    visual, problems, nf1, one_arm = one_arm_result
    scores = score(body, visual, problems, one_arm)
    assert (scores.outcome == "reached").all()
    assert (score(body, visual, problems, one_arm, strict=True).outcome == "reached").mean() >= 0.99
    one = problems["target_mask"].sum(axis=1) == 1
    assert _idle_moves(problems, nf1)[one].mean() > 0.1  # nf1 moves idle joints on a good share of them
    assert _idle_moves(problems, one_arm)[one].mean() < 0.02
    assert not _idle_moves(problems, one_arm)[~one].any()  # two targets: no idle joint, nf1's plan
    _assert_same_plans(one_arm.subset(~one), nf1.subset(~one))


def test_one_arm_planner_falls_back_to_nf1_where_the_slice_plan_is_not_certified(body, one_arm_result, monkeypatch):
    import callosum.plugins.two_arm_planar.planners.nf1_one_arm as one_arm_module

    visual, problems, nf1, _ = one_arm_result
    monkeypatch.setattr(one_arm_module, "_certified", lambda body, traj: np.zeros(len(traj), dtype=bool))
    _assert_same_plans(NF1OneArmPlanner(NF1Config()).plan(body, visual, problems), nf1)


def test_one_arm_planner_plans_posture_goals_without_idle_joints_as_nf1(body, task, hard_problems):
    sub = {k: v[:40] for k, v in hard_problems.items()}
    a = NF1Planner(NF1Config()).plan(body, task, sub)
    _assert_same_plans(NF1OneArmPlanner(NF1Config()).plan(body, task, sub), a)

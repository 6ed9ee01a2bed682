"""Planners: nf1 reaches every hard goal without collisions; straight-line is the baseline."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.framework.drive.scoring import score
from callosum.plugins.two_arm_planar.planners.nf1 import NF1Config, NF1Planner
from callosum.plugins.two_arm_planar.planners.straight_line import StraightLineConfig, StraightLinePlanner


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

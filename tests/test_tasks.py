"""Tasks: samplers, input codes, goals, reach tests; planners on every task."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.framework.drive.scoring import score
from callosum.plugins.two_arm_planar.planners.touch_data import touch_data
from callosum.plugins.two_arm_planar.touch import touching_tip
from helpers import build

TASKS = {
    "posture-to-posture": {},
    "self-touching": {},
    "visual-target": {},
    "visual-target/one-or-two": {"targets": "one-or-two"},
    "dual": {},
}


@pytest.fixture(scope="module", params=list(TASKS))
def sampled(request, body):
    task = build("task", request.param, TASKS[request.param])
    return request.param, task, task.sample(body, 120, np.random.default_rng(5))


def test_samples_are_safe_deterministic_and_encodable(body, sampled):
    name, task, problems = sampled
    assert (body.classify(problems["start"]) == 0).all()
    again = task.sample(body, 120, np.random.default_rng(5))
    for key, value in problems.items():
        np.testing.assert_array_equal(np.nan_to_num(value), np.nan_to_num(again[key]))
    x = task.encode(body, problems["start"], problems)
    assert x.shape == (120, task.n_inputs) and np.isfinite(x).all()
    traj_like = np.repeat(problems["start"][:, None], 3, axis=1)
    np.testing.assert_allclose(task.encode(body, traj_like, problems)[:, 1], x)
    sides = task.input_sides
    assert sorted(sides["left"] + sides["right"]) == list(range(task.n_inputs))
    assert task.load_problems({k: problems[k] for k in task.problem_keys}).keys() == set(task.problem_keys)


@pytest.mark.parametrize("name", list(TASKS))
def test_nf1_solves_every_task_without_collisions(body, name):
    task = build("task", name, TASKS[name])
    problems = task.sample(body, 60, np.random.default_rng(11))
    traj = build("planner", "nf1").plan(body, task, problems)
    s = score(body, task, problems, traj)
    assert (s.min_clearance > 1e-12).all()
    assert np.mean(s.outcome == "reached") >= 0.95


def test_self_touch_planner_reaches_and_finishes_touching(body):
    task = build("task", "self-touching")
    problems = task.sample(body, 200, np.random.default_rng(2))
    traj = build("planner", "nf1").plan(body, task, problems)
    s = score(body, task, problems, traj)
    assert np.mean(s.outcome == "reached") >= 0.98 and (s.outcome != "colliding").all()
    final = traj.final()
    reached = s.outcome == "reached"
    assert (touching_tip(body.forward(final[reached]), problems["target_pos"][reached], 1 / 6) >= 0).all()


def test_straight_line_self_touch_baseline(body):
    task = build("task", "self-touching")
    problems = task.sample(body, 200, np.random.default_rng(2))
    s = score(body, task, problems, build("planner", "straight-line").plan(body, task, problems))
    rates = s.rates()
    assert 0.2 < rates["colliding"] < 0.6 and rates["reached"] > 0.3


def test_self_touch_planning_data_fits_the_dissertations_58_mb(body):
    data = touch_data(body, 32)
    assert data.fields.shape[0] == 56 and data.fields.dtype == np.uint8
    assert data.nbytes <= 58e6
    assert (data.fields == 0).sum(1).min() > 0  # every sensor has touching cells


def test_visual_goal_is_inverse_kinematics_of_the_targets(body):
    task = build("task", "visual-target")
    problems = task.sample(body, 100, np.random.default_rng(0))
    goal = task.goal_postures(body, problems)
    np.testing.assert_allclose(body.forward(goal)[:, [0, 5]], problems["targets"], atol=1e-9)
    assert (body.classify(goal) == 0).all()
    assert task.reached(body, goal, problems).all()
    assert not task.reached(body, problems["start"], problems).any()


def test_one_target_keeps_the_other_arm_at_its_start(body):
    task = build("task", "visual-target", {"targets": "one-or-two"})
    problems = task.sample(body, 300, np.random.default_rng(1))
    mask = problems["target_mask"]
    assert mask.any(1).all() and {tuple(m) for m in mask} == {(True, True), (True, False), (False, True)}
    goal = task.goal_postures(body, problems)
    left_only = mask[:, 0] & ~mask[:, 1]
    np.testing.assert_array_equal(goal[left_only, 2:], problems["start"][left_only, 2:])
    assert np.isnan(problems["targets"][~mask]).all()
    x = task.encode(body, problems["start"], problems)
    assert (x[left_only, 20:] == 0).all() and (x[left_only, 4:20] > 0).any()
    assert (body.classify(goal) == 0).all()


def test_an_idle_arm_holds_its_hand_or_its_joints(body):
    by_hand = build("task", "visual-target", {"targets": "one-or-two"})
    by_joints = build("task", "visual-target", {"targets": "one-or-two", "idle": "joints"})
    problems = by_hand.sample(body, 300, np.random.default_rng(1))
    left_only = problems["target_mask"][:, 0] & ~problems["target_mask"][:, 1]
    goal = by_hand.goal_postures(body, problems)[left_only]
    rows = {k: v[left_only] for k, v in problems.items()}
    assert by_hand.reached(body, goal, rows).all() and by_joints.reached(body, goal, rows).all()
    # the idle right arm drifts by up to 3 deg per joint
    drift = goal.copy()
    drift[:, 2:] += np.random.default_rng(2).uniform(-3, 3, size=(len(goal), 2))
    hand_moved = np.linalg.norm(body.forward(drift)[:, 5] - body.forward(rows["start"])[:, 5], axis=1)
    joint_moved = np.abs(drift[:, 2:] - rows["start"][:, 2:]).max(1)
    np.testing.assert_array_equal(by_hand.reached(body, drift, rows), hand_moved <= 0.05)
    np.testing.assert_array_equal(by_joints.reached(body, drift, rows), joint_moved <= 1.0)
    assert ((hand_moved <= 0.05) & (joint_moved > 1.0)).any() and (hand_moved > 0.05).any()


def test_dual_alternates_tasks_and_silences_the_inactive_code(body):
    task = build("task", "dual")
    problems = task.sample(body, 40, np.random.default_rng(0))
    touch = np.isfinite(problems["target_pos"])
    assert touch.tolist() == [i % 2 == 1 for i in range(40)]
    x = task.encode(body, problems["start"], problems)
    assert (x[touch, 4:36] == 0).all() and (x[~touch, 36:] == 0).all()
    assert (x[touch, 36:] > 0).any(1).all() and (x[~touch, 4:36] > 0).any(1).all()


@pytest.mark.parametrize(
    "name, params",
    [
        ("posture-to-posture", {"continuous": {"enabled": True}}),
        ("visual-target", {"continuous": {"enabled": True}}),
        ("visual-target", {"continuous": {"enabled": True, "hold_max": 3}, "targets": "one-or-two"}),
    ],
)
def test_continuous_movement_chains_goals_to_starts(body, name, params):
    task = build("task", name, params)
    problems = task.sample(body, 50, np.random.default_rng(4))
    goal = task.goal_postures(body, problems)
    np.testing.assert_allclose(problems["start"][1:], goal[:-1], atol=1e-9)
    hold_max = params["continuous"].get("hold_max", 10)
    assert problems["hold"].min() >= 0 and problems["hold"].max() <= hold_max and problems["hold"].any()


@pytest.mark.parametrize(
    "name, bad, message",
    [
        ("self-touching", {"start": np.zeros((3, 4)), "target_pos": np.array([1.0, 9.0, 2.0])}, "target_pos"),
        (
            "visual-target",
            {"start": np.zeros((2, 4)), "targets": np.zeros((2, 2)), "target_mask": np.ones((2, 2))},
            "targets",
        ),
        ("posture-to-posture", {"start": np.zeros((2, 4)), "goal": np.full((2, 4), np.nan)}, "finite"),
    ],
)
def test_bad_problems_are_rejected_with_the_array_named(name, bad, message):
    with pytest.raises(ValueError, match=message):
        build("task", name).load_problems(bad)

"""What the framework reads of a body's effectors (framework/effectors.py), the default
and a body's own step dynamics, and tasks built for bodies of other shapes."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.api import Effector, effector_joints, effector_names, effector_tips, field_shape, joint_mask
from callosum.api import kinematic_step, per_effector_max
from callosum.framework.effectors import advance
from callosum.framework.plugins import registry
from helpers import build, two_arm


def body(name: str):
    return registry().get("body", name).build()


def test_the_two_arm_body_declares_its_arms():
    b = two_arm()
    assert effector_names(b) == ("left", "right") and effector_tips(b) == [0, 5]
    assert effector_joints(b) == {"left": (0, 1), "right": (2, 3)}
    assert b.effectors[0] == Effector("left", (0, 1), 0, b.joint_limits)
    assert field_shape("targets", b) == (2, 2) and field_shape("target_mask", b) == (2,)
    assert field_shape("start", body("three-link-planar")) == (3,)
    assert field_shape("targets", body("one-arm-planar")) == (1, 2)


def test_joint_mask_and_per_effector_max():
    b = two_arm()
    mask = np.array([[True, False], [False, True]])
    np.testing.assert_array_equal(joint_mask(b, mask), [[1, 1, 0, 0], [0, 0, 1, 1]])
    np.testing.assert_array_equal(per_effector_max(b, np.array([[1.0, 5.0, 2.0, 0.5]])), [[5.0, 2.0]])


def test_the_kinematic_step_is_eq_2():
    q = np.zeros((3, 2))
    out = np.array([[0.3, 0.4], [3.0, 4.0], [0.0, 0.0]])
    np.testing.assert_allclose(kinematic_step(q, out, 1.0), [[0.3, 0.4], [0.6, 0.8], [0.0, 0.0]])


def test_a_body_with_its_own_step_moves_by_it():
    class Viscous:  # a body that moves half as far as it is told, whatever eta says
        def step(self, q, out, eta):
            return q + 0.5 * out

    q = np.ones((1, 2))
    np.testing.assert_allclose(advance(Viscous(), q, np.array([[4.0, 0.0]]), 1.0), [[3.0, 1.0]])
    np.testing.assert_allclose(advance(two_arm(), np.zeros((1, 4)), np.array([[4.0, 0, 0, 0]]), 1.0), [[1, 0, 0, 0]])


@pytest.mark.parametrize("name, joints", [("one-arm-planar", 2), ("three-link-planar", 3)])
def test_tasks_take_their_shape_from_the_body(name, joints):
    b = body(name)
    p2p = registry().get("task", "posture-to-posture").build(None, b)
    assert p2p.n_inputs == 2 * joints and dict(p2p.input_sides) == {"arm": (*range(joints), *range(joints, 2 * joints))}
    visual = registry().get("task", "visual-target").build({"targets": "one-or-two"}, b)
    assert visual.n_inputs == joints + 16 and set(visual.input_sides) == {"arm"}
    problems = visual.sample(b, 50, np.random.default_rng(0))
    assert problems["targets"].shape == (50, 1, 2) and problems["target_mask"].all()
    goal = visual.goal_postures(b, problems)
    ok = np.isfinite(goal).all(1)
    assert ok.mean() > 0.95
    np.testing.assert_allclose(b.forward(goal[ok])[:, 0], problems["targets"][ok, 0], atol=1e-6)
    assert visual.reached(b, goal[ok][:, None], {k: v[ok] for k, v in problems.items()})[:, 0].all()


def test_two_arm_tasks_refuse_a_body_without_two_arms():
    with pytest.raises(ValueError, match="self-touching needs a body with two arms"):
        registry().get("task", "self-touching").build(None, body("one-arm-planar"))
    task = registry().get("task", "posture-to-posture").build(None, body("one-arm-planar"))
    with pytest.raises(ValueError, match="needs a body with a 'left' and a 'right' arm"):
        build("architecture", "fully-segregated").build(task.n_inputs, 2, task, 1.0)


def test_two_arm_planners_refuse_other_bodies_and_straight_line_stays_without_a_goal():
    b = body("one-arm-planar")
    task = registry().get("task", "posture-to-posture").build(None, b)
    problems = task.sample(b, 3, np.random.default_rng(0))
    with pytest.raises(ValueError, match="nf1-clear is written for the two-arm planar body"):
        build("planner", "nf1-clear").plan(b, task, problems)
    problems["goal"][1] = np.nan  # a goal that is no posture
    traj = build("planner", "straight-line").plan(b, task, problems)
    assert traj.lengths[1] == 1 and np.allclose(traj.postures[1, 0], problems["start"][1])
    assert traj.lengths[0] > 1

"""The evaluation protocol: separate test and tune streams, per-task step budgets from
the planner, and the strict reading of "reached" (DESIGN §7, docs/decisions.md)."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.framework.drive.protocol import PlannerReference, path_metrics
from callosum.framework.drive.scoring import score
from callosum.framework.seeds import dataset_rng, evaluation_rng
from callosum.framework.drive.trajectories import Trajectories
from callosum.plugins.tasks.self_touching import SelfTouching, SelfTouchingConfig
from callosum.plugins.tasks.visual_target import VisualTarget, VisualTargetConfig
from callosum.plugins.two_arm_planar.touch import surface_frame, touching_tip
from helpers import two_arm


@pytest.mark.parametrize("seed", [0, 1, 5])
def test_test_tune_and_teacher_streams_never_share_a_problem(body, task, seed):
    draws = [
        task.sample(body, 5000, rng)
        for rng in (evaluation_rng(seed, "test"), evaluation_rng(seed, "tune"), dataset_rng(seed))
    ]
    rows = [{tuple(r) for r in np.round(np.hstack([d["start"], d["goal"]]), 9)} for d in draws]
    assert all(len(r) == 5000 for r in rows)
    assert not (rows[0] & rows[1]) and not (rows[0] & rows[2]) and not (rows[1] & rows[2])
    # starts alone never repeat across streams either (a shared start would share a path)
    starts = [{tuple(r) for r in np.round(d["start"], 9)} for d in draws]
    assert not (starts[0] & starts[1])
    again = task.sample(body, 5000, evaluation_rng(seed, "tune"))
    np.testing.assert_array_equal(again["goal"], draws[1]["goal"])  # a stream is deterministic


def test_budget_is_twice_the_planners_length_plus_margin():
    ref = PlannerReference(steps=np.array([10, 0, 200, 57]), reached=np.array([True, False, True, True]))
    np.testing.assert_array_equal(ref.budget(2.0, 20, 400), [40, 400, 400, 134])


def test_path_ratio_compares_steps_on_tasks_both_reached():
    ref = PlannerReference(steps=np.array([10, 20, 30]), reached=np.array([True, True, False]))

    class S:
        outcome = np.array(["reached", "reached", "reached"], dtype=object)

    metrics = dict((name, value) for name, _, value in path_metrics(ref, S(), np.array([15, 20, 90])))
    assert metrics["path_ratio"] == pytest.approx((1.5 + 1.0) / 2)
    assert metrics["planner_mean_steps"] == pytest.approx(20)


def test_strict_self_touch_is_the_half_radius_semicircle(body):
    task = SelfTouching(SelfTouchingConfig(), two_arm())
    rng = np.random.default_rng(0)
    q = rng.uniform(20, 180, (200_000, 4))
    s = rng.uniform(0, 7, len(q))
    problems = {"start": q, "target_pos": s}
    loose = task.reached(body, q[:, None], problems)[:, 0]
    strict = task.reached(body, q[:, None], problems, strict=True)[:, 0]
    assert strict.sum() > 20 and (loose & ~strict).sum() > strict.sum()
    assert not (strict & ~loose).any()
    pts = body.forward(q)
    centre, _ = surface_frame(pts, s)
    r = body.config.sensor_radius
    tip = touching_tip(pts, s, r)  # the contact tip (A or F) inside the full semicircle
    tip_dist = np.linalg.norm(pts[np.arange(len(q)), np.maximum(tip, 0)] - centre, axis=1)
    assert tip_dist[strict].max() <= r / 2 + 1e-12
    assert tip_dist[loose & ~strict].min() > r / 2 - 1e-12


def test_strict_visual_target_holds_the_idle_arm_at_every_step(body):
    task = VisualTarget(VisualTargetConfig(targets="one-or-two"), two_arm())
    problems = task.sample(body, 400, np.random.default_rng(1))
    row = int(np.flatnonzero(problems["target_mask"][:, 0] & ~problems["target_mask"][:, 1])[0])
    one = {k: v[row : row + 1] for k, v in problems.items()}
    start, goal = one["start"][0], task.goal_postures(body, one)[0]
    t = np.linspace(0, 1, 41)[:, None]
    path = start + t * (goal - start)
    path[:, 2] += 10 * np.sin(np.pi * t[:, 0])  # the idle right arm swings out and back
    traj = Trajectories(path[None], np.array([41]), 400)
    assert score(body, task, one, traj).outcome[0] == "reached"  # the loose reading
    assert score(body, task, one, traj, strict=True).outcome[0] != "reached"
    still = start + t * (goal - start)
    assert score(body, task, one, Trajectories(still[None], np.array([41]), 400), strict=True).outcome[0] == "reached"


def test_mean_step_bootstrap_interval_brackets_the_mean():
    from callosum.framework.drive.rollout import Evaluation

    rng = np.random.default_rng(0)
    steps = rng.integers(5, 50, 3000)
    moved = steps[:, None] * (np.array([-0.3, 0.1, 0.0, 0.2]) + rng.normal(0, 0.2, (3000, 4)))
    ev = Evaluation(None, None, steps, None, {}, moved_by=moved)
    low, high = ev.mean_step_ci()
    assert np.all(low < ev.mean_step) and np.all(ev.mean_step < high)
    assert np.all(high - low < 0.05) and low[0] < -0.25 and high[1] > 0.05
    np.testing.assert_array_equal(ev.mean_step_ci(), ev.mean_step_ci())  # seeded: deterministic

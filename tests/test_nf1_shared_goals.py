"""The tasks of a batch that share a goal posture share its wavefront, and each plan is
the one its task gets alone: the same postures, targets, lengths and status, bit for bit
(a relabelling round's branch points are such tasks: several seeds branch on one task)."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.framework.contracts import as_problems
from callosum.framework.plan.cmaps import config_space_map
from callosum.plugins.two_arm_planar.planners import nf1_kernels as K
from callosum.plugins.two_arm_planar.planners.touch_data import EMPTY_FIELDS, EMPTY_INDEX
from helpers import build, two_arm
from test_nf1_links import _without_cube


@pytest.fixture(scope="module")
def grid() -> K.Grid:
    return K.grid_of(config_space_map(two_arm(), 32))


def test_goal_groups_put_the_tasks_of_one_goal_together_in_their_order() -> None:
    a, b, c = np.zeros(4), np.ones(4), np.full(4, 2.0)
    goals = np.stack([a, b, a, c, b, a])
    arcs = np.array([np.nan, np.nan, np.nan, np.nan, np.nan, 0.5])  # the last: a touch target
    order, bounds = K.goal_groups(goals, arcs)
    groups = [order[lo:hi].tolist() for lo, hi in zip(bounds[:-1], bounds[1:])]
    assert groups == [[0, 2], [1, 4], [3], [5]]
    assert K.goal_groups(np.zeros((0, 4)), np.zeros(0))[1].tolist() == [0]


def _alone(starts, goals, where, threads=1):
    """Each task planned in a batch of its own."""
    steps = K.Steps(1.0, 0.25, 2000)
    touch = K.Touch(EMPTY_FIELDS, EMPTY_INDEX, 1.0, 0.25, 8)
    geom, nan = K.geometry_of(two_arm()), np.full(1, np.nan)
    return [
        K.plan_batch(starts[i : i + 1], goals[i : i + 1], nan, where, geom, touch, steps, threads)
        for i in range(len(starts))
    ]


def _together(starts, goals, where, threads):
    steps = K.Steps(1.0, 0.25, 2000)
    touch = K.Touch(EMPTY_FIELDS, EMPTY_INDEX, 1.0, 0.25, 8)
    arcs = np.full(len(starts), np.nan)
    return K.plan_batch(starts, goals, arcs, where, K.geometry_of(two_arm()), touch, steps, threads)


def _assert_each_as_alone(together, alone) -> np.ndarray:
    q, p, lengths, status = together
    for i, (q1, p1, n1, s1) in enumerate(alone):
        assert (lengths[i], status[i]) == (n1[0], s1[0]), i
        np.testing.assert_array_equal(q[i], q1[0], err_msg=f"postures of task {i}")
        np.testing.assert_array_equal(p[i], p1[0], err_msg=f"targets of task {i}")
    return status


@pytest.mark.parametrize("threads", [1, 2])
def test_starts_sharing_a_goal_get_the_plans_they_get_alone(grid, hard_problems, threads) -> None:
    """Five starts to each goal, the farthest first, so that the later ones enter a
    wavefront grown past their cells (and one start taken from another task)."""
    starts, goals = hard_problems["start"][:24], hard_problems["goal"][:24]
    mixes = [0.0, 0.4, 0.7, 0.9]
    s = np.concatenate(
        [
            np.stack([(1 - m) * a + m * g for m in mixes] + [starts[(i + 7) % 24]])
            for i, (a, g) in enumerate(zip(starts, goals))
        ]
    )
    g = np.repeat(goals, 5, axis=0)
    assert len(K.goal_groups(g, np.full(len(g), np.nan))[1]) - 1 == 24
    status = _assert_each_as_alone(_together(s, g, grid, threads), _alone(s, g, grid))
    assert (status == K.OK).sum() >= 100  # of 120 (a start mixed toward its goal may touch)


def test_a_shared_wavefront_keeps_each_starts_own_failure(grid, hard_problems) -> None:
    """On maps where one start's cells are blocked (its cells two cells away), where none
    is free (no start cell) and where they are an island (unreachable), beside starts
    that do reach the goal, before and after them in the group."""
    a, goal = hard_problems["start"][0], hard_problems["goal"][0]
    others = [0.5 * hard_problems["start"][k] + 0.5 * goal for k in (1, 2)]
    seen: set[int] = set()
    for where in (_without_cube(grid, a, 1), _without_cube(grid, a, 3), _without_cube(grid, a, 3, keep=1)):
        s = np.stack([others[0], a, others[1], a])
        g = np.repeat(goal[None], 4, axis=0)
        seen |= set(_assert_each_as_alone(_together(s, g, where, 1), _alone(s, g, where)).tolist())
    assert seen == {K.OK, K.NO_START_CELL, K.UNREACHABLE}


def test_the_nf1_planner_plans_repeated_goals_as_each_task_alone(hard_problems) -> None:
    """Through the planner: tasks whose goals repeat, in no particular order, come back in
    their own order with their own plans (the planner sorts them by goal and back)."""
    body, task, planner = two_arm(), build("task", "posture-to-posture"), build("planner", "nf1")
    pick = np.random.default_rng(0).integers(0, 12, size=40)
    mix = np.random.default_rng(1).uniform(0.0, 0.8, size=(40, 1))
    goals = hard_problems["goal"][pick]
    problems = {"start": (1 - mix) * hard_problems["start"][pick] + mix * goals, "goal": goals}
    together = planner.plan(body, task, as_problems(problems))
    for i in range(40):
        alone = planner.plan(body, task, as_problems({k: v[i : i + 1] for k, v in problems.items()}))
        n = int(alone.lengths[0])
        assert together.lengths[i] == n
        np.testing.assert_array_equal(together.postures[i, :n], alone.postures[0, :n])
        np.testing.assert_array_equal(together.targets[i, :n], alone.targets[0, :n])

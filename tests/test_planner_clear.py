"""nf1-clear: nf1-one-arm on a thickened map keeps more room between the arms, reaches
every goal nf1-one-arm reaches, and leaves touch tasks to nf1-one-arm."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from callosum.framework.drive.scoring import score
from callosum.plugins.two_arm_planar.planners.nf1 import NF1Config
from callosum.plugins.two_arm_planar.planners.nf1_clear import NF1ClearConfig, NF1ClearPlanner
from callosum.plugins.two_arm_planar.planners.nf1_one_arm import NF1OneArmPlanner
from test_planners import _assert_same_plans, one_arm_result  # noqa: F401  (its 300 visual tasks and plans)
from helpers import two_arm


@pytest.fixture(scope="module")
def visual_plans(body, one_arm_result):
    """nf1-one-arm and nf1-clear on test_planners.py's 300 visual-target tasks (one or two targets)."""
    visual, problems, _, one_arm = one_arm_result
    return visual, problems, one_arm, NF1ClearPlanner(NF1ClearConfig()).plan(body, visual, problems)


def _min_clearance(body, traj):
    n, width, _ = traj.postures.shape
    c = body.clearance(np.nan_to_num(traj.postures).reshape(-1, 4)).reshape(n, width)
    return np.where(np.arange(width)[None] < traj.lengths[:, None], c, np.inf).min(axis=1)


def test_clear_planner_reaches_every_goal_with_more_room_between_the_arms(body, visual_plans):
    visual, problems, one_arm, clear = visual_plans
    assert (score(body, visual, problems, clear).outcome == "reached").all()
    assert (score(body, visual, problems, clear, strict=True).outcome == "reached").mean() >= 0.99
    tight, roomy = _min_clearance(body, one_arm), _min_clearance(body, clear)
    assert (tight < body.thickness).mean() > 0.1  # nf1-one-arm's smoothing comes within the thickness
    assert (roomy < body.thickness).mean() < 0.02
    assert np.median(roomy) > np.median(tight) + 0.02
    assert clear.lengths.mean() > one_arm.lengths.mean()  # the room costs steps: the budget grows with them


def test_clear_planner_falls_back_to_one_arm_where_the_thick_map_does_not_reach(body, visual_plans, monkeypatch):
    import callosum.plugins.two_arm_planar.planners.nf1_clear as clear_module

    visual, problems, one_arm, _ = visual_plans

    def never(body, task, problems, traj, strict=False):
        scores = score(body, task, problems, traj, strict)
        return dataclasses.replace(scores, outcome=np.full(len(scores.outcome), "colliding"))

    monkeypatch.setattr(clear_module, "score", never)
    _assert_same_plans(NF1ClearPlanner(NF1ClearConfig()).plan(body, visual, problems), one_arm)


def test_clear_planner_leaves_touch_tasks_to_one_arm(body):
    from callosum.plugins.tasks.dual import Dual, DualConfig

    dual = Dual(DualConfig(visual={"targets": "one-or-two"}), two_arm())
    problems = dual.sample(body, 40, np.random.default_rng(3))
    touch = np.isfinite(np.asarray(problems["target_pos"], dtype=float))
    assert 0 < touch.sum() < len(touch)
    one_arm = NF1OneArmPlanner(NF1Config()).plan(body, dual, problems)
    clear = NF1ClearPlanner(NF1ClearConfig()).plan(body, dual, problems)
    _assert_same_plans(clear.subset(touch), one_arm.subset(touch))
    assert (score(body, dual, problems, clear).outcome == "reached").all()

"""Scoring: five outcomes in the order of DESIGN §7, plus thick-arm contact."""

from __future__ import annotations

import numpy as np

from callosum.framework.drive.scoring import OUTCOMES, score
from callosum.framework.drive.trajectories import Trajectories

SAFE_A = [90.0, 180.0, 90.0, 180.0]
SAFE_B = [120.0, 150.0, 120.0, 150.0]


def _batch(paths: list[list[list[float]]], budget: int) -> Trajectories:
    width = max(len(p) for p in paths)
    q = np.full((len(paths), width, 4), np.nan)
    for i, p in enumerate(paths):
        q[i, : len(p)] = p
    return Trajectories(q, np.array([len(p) for p in paths]), budget)


def _goals(n: int) -> dict[str, np.ndarray]:
    return {"start": np.tile(SAFE_A, (n, 1)), "goal": np.tile(SAFE_B, (n, 1))}


def test_each_outcome(body, task):
    line = np.linspace(SAFE_A, SAFE_B, 6).tolist()
    paths = [
        line,  # reached
        [SAFE_A, [120, 60, 100, 110], [100, 110, 120, 60]],  # colliding (forearms cross)
        line[:3],  # stopped short of the goal
        [SAFE_A, [90, 180, 90, 185]],  # out of bounds
        [SAFE_A, [91, 180, 90, 180], SAFE_A, [91, 180, 90, 180]],  # oscillating: budget used
    ]
    s = score(body, task, _goals(5), _batch(paths, budget=3))
    assert s.outcome.tolist() == ["reached", "colliding", "stopped", "out of bounds", "oscillating"]
    assert s.step.tolist() == [5, 2, 2, 1, 3]
    assert s.thick_contact.tolist() == [False, True, False, False, False]
    rates = s.rates()
    assert all(rates[k] == 0.2 for k in OUTCOMES) and rates["thick contact"] == 0.2


def test_collision_takes_precedence_over_reaching_on_the_same_step(body, task):
    # The final step crosses the other arm and lands on the goal: it is a collision.
    start = [120, 60, 100, 110]
    problems = {"start": np.array([start]), "goal": np.array([[100, 110, 120, 60.0]])}
    s = score(body, task, problems, _batch([[start, [100, 110, 120, 60]]], budget=10))
    assert s.outcome.tolist() == ["colliding"]


def test_reached_means_within_tolerance_max_norm(body, task):
    near_goal = (np.array(SAFE_B) + [0.9, -0.9, 0.9, 0]).tolist()
    too_far = (np.array(SAFE_B) + [0, 0, 1.1, 0]).tolist()
    s = score(body, task, _goals(2), _batch([[SAFE_A, near_goal], [SAFE_A, too_far]], budget=10))
    assert s.outcome.tolist() == ["reached", "stopped"]


def test_thick_contact_without_collision(body, task):
    lean = np.degrees(np.arccos(0.45))
    s = score(body, task, _goals(1), _batch([[SAFE_A, [90, 180, lean, 180]]], budget=10))
    assert s.outcome.tolist() == ["stopped"] and s.thick_contact.tolist() == [True]
    assert abs(s.min_clearance[0] - 0.1) < 1e-9

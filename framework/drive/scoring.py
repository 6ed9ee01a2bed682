"""Scoring trajectories into outcomes (DESIGN §7), shared by planners and networks.

Every trajectory ends in exactly one outcome, checked in this order at each step, the
collision test certified continuously along the step (body.polyline_check):
colliding → out of bounds → reached → stopped (ended early) → oscillating (budget used).
Thick-arm contact (clearance below the body's thickness anywhere along the path) is
reported beside the outcome.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from callosum.framework.drive.trajectories import Trajectories

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Problems, Task

OUTCOMES = ("reached", "colliding", "stopped", "out of bounds", "oscillating")


@dataclass
class Scores:
    """The outcome of every trajectory of a batch (:func:`score`), one entry per problem."""

    outcome: np.ndarray  # (n,) str, one of OUTCOMES
    step: np.ndarray  # (n,) step index at which the outcome was decided
    thick_contact: np.ndarray  # (n,) bool
    min_clearance: np.ndarray  # (n,) float

    def rates(self) -> dict[str, float]:
        """Fraction of trajectories per outcome, plus thick-arm contact."""
        rates = {name: float(np.mean(self.outcome == name)) for name in OUTCOMES}
        rates["thick contact"] = float(np.mean(self.thick_contact))
        return rates


def _first(mask: np.ndarray) -> np.ndarray:
    """Index of the first True along axis 1, or a large sentinel if none."""
    never = np.iinfo(np.int64).max
    return np.where(mask.any(axis=1), mask.argmax(axis=1), never)


def reached_along(body: Body, task: Task, q: np.ndarray, problems: Problems, strict: bool = False) -> np.ndarray:
    """(n, T) bool: reached at each posture of the paths q (n, T, n_joints). The ``strict`` reading
    uses the task's strict posture rule and, for a task that declares ``holding`` (arms
    without a target stay put), requires it at every step so far."""
    reached = task.reached(body, q, problems, strict=strict)
    holding = getattr(task, "holding", None)
    if strict and holding is not None:
        reached &= np.logical_and.accumulate(holding(body, q, problems), axis=1)
    return reached


def score(body: Body, task: Task, problems: Problems, traj: Trajectories, strict: bool = False) -> Scores:
    """Outcome of every trajectory in the batch (vectorised; no loop over postures);
    ``strict``: "reached" under the task's strict reading (``reached_along``)."""
    width = traj.postures.shape[1]
    valid = np.arange(width)[None, :] < traj.lengths[:, None]
    q = np.where(valid[..., None], traj.postures, np.nan)
    min_clearance, hit, thick = body.polyline_check(q, traj.lengths)
    never = np.iinfo(np.int64).max
    hit = np.where(hit >= 0, hit, never)
    oob = _first(valid & ~body.in_bounds(np.nan_to_num(q, nan=body.joint_limits[0])))
    reached = _first(valid & reached_along(body, task, q, problems, strict))
    events = np.stack([hit, oob, reached])  # order = precedence at equal steps
    first = events.min(axis=0)
    kind = events.argmin(axis=0)
    names = np.array(["colliding", "out of bounds", "reached"])
    ran_out = traj.steps >= traj.budget
    outcome = np.where(first < never, names[kind], np.where(ran_out, "oscillating", "stopped"))
    step = np.where(first < never, first, traj.steps)
    return Scores(
        outcome=outcome.astype(object),
        step=step,
        thick_contact=thick,
        min_clearance=min_clearance,
    )

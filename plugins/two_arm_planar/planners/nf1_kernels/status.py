"""Outcome codes of one plan (``plan_one``'s status), with their names."""

from __future__ import annotations

OK, NO_GOAL_CELL, NO_START_CELL, UNREACHABLE, STUCK, BUDGET = 0, 1, 2, 3, 4, 5
STATUS_NAMES = (
    "ok",
    "no free cell visible from goal",
    "no free cell visible from start",
    "goal unreachable on the grid",
    "stuck",
    "step budget used",
)

"""The one record a run's numbers travel in, from the code that measures them to the database."""

from __future__ import annotations

from typing import NamedTuple


class Metric(NamedTuple):
    """A named number: ``step`` is 0 for an outcome or total, the epoch for a learning
    curve (the ``metrics`` table's columns, in its order)."""

    name: str
    step: int
    value: float

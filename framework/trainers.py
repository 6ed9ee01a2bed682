"""The trainer contract: a way of training a run's network that a plugin provides and a
study selects (``trainer = { name = "…" }``), in place of the default, imitating a
planner's teacher (``training``).

A trainer is a component of kind ``trainer`` (hook ``callosum_trainers``). Its object
provides ``unfit(shape)`` → why it cannot train a run of this
:class:`~callosum.framework.contracts.RunShape` (its task, untrained network and body),
or None — checked when a study is validated — and ``train(network, body, task, seed)``,
which trains ``network`` in place and returns its learning curves and totals as
``(name, step, value)`` triples (the run's training metrics, e.g. ``("train_loss", k,
loss)``). Everything that decides the result must be in the trainer's config or drawn
from ``seed``: the trained weights are cached by the run's resolved config (the
trainer's table with it) and its components' code, and reused by every run that shares
them. A run with a trainer has no ``training`` table, and its ``planner`` is optional:
it is never a teacher there, only the yardstick of the evaluation's step budget and
path ratio when one is named (without one every task gets ``rollout.max_steps``).

Plugin authors import :class:`Trainer` from :mod:`callosum.api`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    from callosum.framework.network import Network

TrainingMetric = tuple[str, int, float]
"""One training metric: its name, its step (0 for a total, k along a learning curve), its value."""


@runtime_checkable
class Trainer(Protocol):
    """Trains a run's network by a method of its own (the ``trainer`` a study names)."""

    def unfit(self, shape: Any) -> str | None:
        """Why this trainer cannot train a run of this shape (a
        :class:`~callosum.framework.contracts.RunShape`: its task, untrained network and
        body), or None; checked when a study is validated."""
        ...

    def train(self, network: Network, body: Any, task: Any, seed: int) -> Sequence[TrainingMetric]:
        """Train ``network`` in place for ``body`` and ``task`` (the run's, built), every
        random draw from ``seed``; the training's metrics, ``(name, step, value)``."""
        ...

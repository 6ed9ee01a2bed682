"""A run's network exactly as it was scored, and scoring a network as the run scored its
own (DESIGN §7): one home for the runner, the probes, the figures, ``callosum evaluate``,
:func:`callosum.load_network` and the layered architectures' frozen base.

:func:`scored_network` rebuilds the network: from the run's saved weights file (lesions
are in it) or, without one, the run's trained network (trained here, or from the
trained-network cache, which the runs that differ only in their evaluation share: the
dual task's two halves, lesioned and intact runs) with the run's ``evaluation.lesion``
cut; with the run's settle steps and rollout. :func:`score_network` drives and scores a
network on problems as the run did: its rollout, its settle steps first, its per-task
step budget (:func:`~callosum.framework.drive.protocol.step_budget`), chained when the run
set ``evaluation.chain``. Which problems the run was scored on (its own evaluation
problems, a dual run's half included) is :func:`~callosum.framework.drive.protocol.evaluation_problems`.

Nothing below the runner, the probes, the figures and the command line imports this
module: it needs both the networks (:mod:`callosum.framework.learn`) and the rollout.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from callosum.framework.drive.protocol import planner_reference, require_chained, step_budget
from callosum.framework.drive.rollout import Evaluation, evaluate, evaluate_chained

if TYPE_CHECKING:
    from callosum.framework.configs import RolloutConfig
    from callosum.framework.contracts import ArchitectureBuilder, Body, Planner, Problems, Task
    from callosum.framework.learn.networks import Network
    from callosum.framework.store.metric import Metric
    from callosum.framework.study import RunSpec


@dataclass(frozen=True)
class ScoredNetwork:
    """A run's network as the run scored it: the run, its built body and task, the network
    (weights and lesions as scored), the settle steps a recurrent network rests before the
    target shows, and the rollout it is driven by. ``training``: the training metrics when
    the network was trained (or taken from the cache) here, empty when read from a weights
    file."""

    spec: RunSpec
    body: Body
    task: Task
    model: Network
    settle: int
    rollout: RolloutConfig
    training: list[Metric] = field(default_factory=list)

    @property
    def chain(self) -> int:
        """Problems per chain when the run evaluated continuous movement, else 0."""
        return int(self.spec.evaluation.chain or 0)

    def with_model(self, model: Network) -> ScoredNetwork:
        """The same run scored with another network (a lesioned copy, say)."""
        return replace(self, model=model)


def scored_network(
    spec: RunSpec,
    body: Body | None = None,
    task: Task | None = None,
    *,
    weights: Path | None = None,
    run_dir: Path | None = None,
    planner: Planner | None = None,
    builder: ArchitectureBuilder | None = None,
) -> ScoredNetwork:
    """Network run ``spec``'s network exactly as it was scored. ``weights``: the run's
    saved weights file (``weights.pt``: the network as scored, lesions included), used when
    it exists; else the run's trained network (:func:`~callosum.framework.learn.trained.trained_network`:
    trained with its checkpoint in ``run_dir`` — a temporary folder when None — or taken
    from the trained-network cache) with the run's ``evaluation.lesion`` blocks cut.
    ``body``, ``task``, ``planner`` (the teacher) and ``builder`` (the architecture): the
    run's built components, built here when not given."""
    from callosum.framework.learn.networks import load_weights
    from callosum.framework.learn.trained import build_network, settle_steps, trained_network

    body = body if body is not None else spec.component("body")
    task = task if task is not None else spec.component("task")
    assert spec.rollout is not None  # a network run: RunSpec fills its rollout config in
    training: list[Metric] = []
    if weights is not None and Path(weights).exists():
        model = build_network(spec, body, task, builder)
        model.load_state_dict(load_weights(Path(weights))[0])
    else:
        if run_dir is None:
            with tempfile.TemporaryDirectory() as tmp:
                model, training = trained_network(spec, body, task, Path(tmp), planner, builder)
        else:
            model, training = trained_network(spec, body, task, run_dir, planner, builder)
        for block in spec.evaluation.lesion or ():
            model.lesion(block)
    return ScoredNetwork(spec, body, task, model, settle_steps(spec), spec.rollout, training)


def score_network(
    net: ScoredNetwork,
    problems: Problems,
    *,
    budget: np.ndarray | Literal["run"] | None = "run",
    strict: bool = False,
    keep_hidden: int = 0,
    keep_trajectories: bool = False,
) -> Evaluation:
    """Drive ``net``'s network on ``problems`` and score every trajectory as the run scored
    its own (the runner's evaluation): its rollout and settle steps, chained when the run
    set ``evaluation.chain`` (the problems must then chain; tasks past the last whole chain
    are left out). ``budget``: each task's step allowance — ``"run"`` (default) the run's
    rule on these problems (its planner plans them, uncached: for the run's own problems
    pass :func:`~callosum.framework.drive.protocol.step_budget` of their cached
    :func:`~callosum.framework.drive.protocol.planner_reference`), an array (n,) as given,
    None the rollout's ``max_steps`` for every task. ``strict``: reached under the task's
    strict reading. ``keep_hidden``: hidden activations of the first that many trajectories
    (not of chains); ``keep_trajectories``: every trajectory (``Evaluation.trajectories``)."""
    spec, body, task = net.spec, net.body, net.task
    if isinstance(budget, str) and spec.planner is None:  # a trainer's run without one
        budget = None
    elif isinstance(budget, str):
        budget = step_budget(spec, planner_reference(spec, body, task, problems, cache=False))
    if net.chain:
        require_chained(body, task, problems, "evaluation.chain")
        return evaluate_chained(
            net.model,
            body,
            task,
            problems,
            net.rollout,
            net.chain,
            settle=net.settle,
            budget=budget,
            strict=strict,
            keep_trajectories=keep_trajectories,
        )
    return evaluate(
        net.model,
        body,
        task,
        problems,
        net.rollout,
        keep_hidden=keep_hidden,
        settle=net.settle,
        budget=budget,
        strict=strict,
        keep_trajectories=keep_trajectories,
    )

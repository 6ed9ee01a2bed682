"""Relabelling rounds of a seed ensemble (issue 31): every seed rolls out its own network
on its own training tasks and branches with its own draws, exactly as
:func:`~callosum.framework.learn.relabel.own_rollout_sequences` does for that seed
alone; then the planner continues from every seed's branch points in one call (one
batch on all cores, instead of one call per seed), and each seed's continuations join
its own rows (:meth:`~callosum.framework.learn.ensemble_pairs.EnsembleRows.grow`), weighted as
:meth:`~callosum.framework.learn.pairs.Pairs.append` weights them.

A planner's trajectory for a problem does not depend on the other problems of its batch
(the planner contract; tests/test_ensemble_relabel.py holds nf1 and nf1-clear to it), so
one call gives each seed the continuations its own call would have given.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Iterator, Sequence

import numpy as np
import torch

from callosum.framework.configs import RelabelConfig, RolloutConfig, TrainingConfig
from callosum.framework.contracts import as_problems, problem_arrays
from callosum.framework.store.cores import borrowing
from callosum.framework.drive.trajectories import Trajectories
from callosum.framework.learn.datasets import TeacherDataset
from callosum.framework.learn.relabel import Branches, Relabelled, branch_points, continued
from callosum.framework.learn.weighting import loss_weights, subset_weights
from callosum.framework.progress import stage

PLAN_CHUNK = (
    2048  # problems per planner call: bounds its buffers (8,192 p2p ones took ~1 GB; 42,000 self-touching 18 GB)
)

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Planner, Problems, Task
    from callosum.framework.learn.networks import Network


def relabel_round(
    models: Sequence[Network],
    dataset: TeacherDataset,
    planner: Planner,
    rollout: RolloutConfig,
    cfg: RelabelConfig,
    *,
    target: str,
    teacher_ids: Sequence[np.ndarray],
    seeds: Sequence[int],
    number: int,
) -> Iterator[Relabelled | None]:
    """Round ``number``'s relabelled sequences of every seed in turn (None: none of its
    branches reached the goal), each drawn from the generator ``train_pairs`` gives that
    seed's round (:func:`~callosum.framework.learn.phases.phased_training`). Lazily: a
    seed's branch points are dropped once its sequences are made, so that only one seed's
    sequences are held at a time (take each seed's rows before the next)."""
    body, task = dataset.body, dataset.task
    stage(f"relabelling round {number}: {len(models)} networks rolled out on {cfg.problems} training tasks each")
    branches = [
        branch_points(
            model,
            body,
            task,
            dataset.problems,
            rollout,
            cfg,
            settle=0,
            teacher_ids=ids,
            rng=np.random.default_rng([seed, 10**6 + number]),
        )
        for model, ids, seed in zip(models, teacher_ids, seeds)
    ]
    counts = [len(b.branch) for b in branches]
    stage(f"relabelling round {number}: the planner on from {sum(counts)} branch points, in one batch")
    held: list[Branches | None] = list(branches)
    del branches
    for s, plan in enumerate(plan_together(planner, body, task, [b.onward for b in held if b is not None])):
        branch, held[s] = held[s], None
        assert branch is not None
        yield continued(branch, plan, body, task, strict=bool(cfg.strict), target=target)


def plan_together(planner: Planner, body: Body, task: Task, batches: Sequence[Problems]) -> Iterator[Trajectories]:
    """The planner's trajectories for each batch of problems in turn, planned as one
    stream in chunks of :data:`PLAN_CHUNK` that run across the batches' boundaries (each
    call on all cores). Chunks are planned as they are needed and dropped once every
    batch they hold is yielded, so no more than a batch's trajectories are held at once."""
    names = list(problem_arrays(batches[0]))
    joined = {k: np.concatenate([problem_arrays(b)[k] for b in batches]) for k in names}
    ends = np.cumsum([len(b["start"]) for b in batches])
    chunks: list[tuple[int, Trajectories]] = []
    planned = 0  # problems planned so far
    start = 0
    for end in ends.tolist():
        while planned < end:
            chunk = as_problems({k: v[planned : planned + PLAN_CHUNK] for k, v in joined.items()})
            with borrowing():  # a worker waiting for this row lends its threads
                chunks.append((planned, planner.plan(body, task, chunk)))
            planned += len(chunk["start"])
        chunks = [(lo, plan) for lo, plan in chunks if lo + len(plan) > start]  # those done with are dropped
        pieces = [
            plan.subset(np.arange(max(lo, start), min(lo + len(plan), end)) - lo) for lo, plan in chunks if lo < end
        ]
        yield Trajectories.concatenate(pieces) if len(pieces) != 1 else pieces[0]
        start = end


def new_pairs(
    new: Relabelled, dataset: TeacherDataset, cfg: TrainingConfig, output_scale: float, weight_mean: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """A round's scored samples as one seed's rows: inputs and scaled teacher outputs side
    by side (as :class:`~callosum.framework.learn.ensemble.EnsembleRows` keeps them) and
    their loss weights, as ``train_pairs``' ``grow`` and ``Pairs.append`` make them."""
    keep = new.scored
    of = np.repeat(np.arange(len(new.lengths)), new.lengths)[keep]
    problems = as_problems({k: v[of] for k, v in new.problems.items()})
    x = dataset.task.encode(dataset.body, new.posture[keep], problems).astype(np.float32)
    raw = new.target[keep].astype(np.float32)
    w = loss_weights(raw, cfg.loss_floor) / weight_mean
    if cfg.subset_weights:
        w = w * subset_weights(dataset.task, cfg.subset_weights, problems)
    y = (raw / output_scale).astype(np.float32)
    return torch.from_numpy(np.concatenate([x, y], axis=1)), torch.from_numpy(w.astype(np.float32))

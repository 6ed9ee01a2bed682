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

from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterator, Sequence, cast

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
    """The planner's trajectories for each batch of problems in turn, planned in calls of
    about :data:`PLAN_CHUNK` problems (each call on all cores). A call takes a batch's next
    problems and, with them, every later batch's problems that share their goal (each
    field but the start: the seeds of a round branch on the same training tasks), so that
    a planner that shares work between such problems does it once (nf1: their wavefront).
    Those wait, unpadded (:class:`Held`), for their batch's turn; a batch's trajectories
    are padded as it is yielded, so no more than one batch's are held padded at a time."""
    names = list(problem_arrays(batches[0]))
    joined = {k: np.concatenate([problem_arrays(b)[k] for b in batches]) for k in names}
    sizes = [len(problem_arrays(b)["start"]) for b in batches]
    owner = np.repeat(np.arange(len(batches)), sizes)
    goal = goal_labels(joined)
    planned = np.zeros(len(owner), dtype=bool)
    ahead: list[Held] = []  # later batches' trajectories, planned with an earlier batch's
    for s, lo in enumerate(np.cumsum([0, *sizes[:-1]]).tolist()):
        split = [h.split(owner[h.rows] == s) for h in ahead]
        mine, ahead = [m for m, _ in split], [rest for _, rest in split if len(rest.rows)]
        todo = lo + np.flatnonzero(~planned[lo : lo + sizes[s]])
        while len(todo):
            later = ~planned & (owner > s)
            shares = np.bincount(goal[later], minlength=len(owner))[goal[todo]]
            n = max(1, int(np.searchsorted(np.cumsum(1 + shares), PLAN_CHUNK, side="right")))
            block, todo = todo[:n], todo[n:]
            rows = np.concatenate([block, np.flatnonzero(later & np.isin(goal, goal[block]))])
            planned[rows] = True
            with borrowing():  # a worker waiting for this row lends its threads
                plan = planner.plan(body, task, as_problems({k: v[rows] for k, v in joined.items()}))
            now, rest = Held.of(plan, rows).split(np.arange(len(rows)) < n)
            mine.append(now)
            if len(rest.rows):
                ahead.append(rest)
        batch = Held.concatenate(mine) if mine else Held.none(joined["start"].shape[1])
        yield batch.padded().subset(np.argsort(batch.rows))


@dataclass(frozen=True)
class Held:
    """Trajectories without their NaN padding: each one's valid postures (and targets)
    end to end, ``rows`` its problem's place in :func:`plan_together`'s stream."""

    rows: np.ndarray
    lengths: np.ndarray
    budget: np.ndarray
    postures: np.ndarray  # (Σ lengths, n_joints)
    targets: np.ndarray | None

    @staticmethod
    def of(plan: Trajectories, rows: np.ndarray) -> Held:
        valid = np.arange(plan.postures.shape[1]) < plan.lengths[:, None]
        targets = None if plan.targets is None else plan.targets[valid]
        budget = np.broadcast_to(plan.budget, plan.lengths.shape).copy()
        return Held(rows, plan.lengths, budget, plan.postures[valid], targets)

    def split(self, keep: np.ndarray) -> tuple[Held, Held]:
        """(the trajectories where ``keep``, the others)."""
        each = np.repeat(keep, self.lengths)

        def part(rows: np.ndarray, steps: np.ndarray) -> Held:
            targets = None if self.targets is None else self.targets[steps]
            return Held(self.rows[rows], self.lengths[rows], self.budget[rows], self.postures[steps], targets)

        return part(keep, each), part(~keep, ~each)

    @staticmethod
    def none(n_joints: int) -> Held:
        """No trajectories (a batch without problems)."""
        empty = np.zeros((0, n_joints))
        return Held(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), empty, empty)

    @staticmethod
    def concatenate(parts: list[Held]) -> Held:
        targets = (
            None
            if any(p.targets is None for p in parts)
            else np.concatenate([cast(np.ndarray, p.targets) for p in parts])
        )
        rows, lengths, budget, postures = (
            np.concatenate([getattr(p, k) for p in parts]) for k in ("rows", "lengths", "budget", "postures")
        )
        return Held(rows, lengths, budget, postures, targets)

    def padded(self) -> Trajectories:
        width = int(self.lengths.max(initial=1))
        valid = np.arange(width) < self.lengths[:, None]

        def pad(flat: np.ndarray) -> np.ndarray:
            out = np.full((len(self.lengths), width, flat.shape[1]), np.nan)
            out[valid] = flat
            return out

        targets = None if self.targets is None else pad(self.targets)
        return Trajectories(pad(self.postures), self.lengths, self.budget, targets)


def goal_labels(problems: dict[str, np.ndarray]) -> np.ndarray:
    """Per problem, the first problem with the same goal: every field but the start equal,
    bit for bit (each problem its own where there is no other field)."""
    n = len(problems["start"])
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    fields = [
        np.ascontiguousarray(v).reshape(n, -1).view(np.uint8).reshape(n, -1)
        for k, v in problems.items()
        if k != "start"
    ]
    if not fields:
        return np.arange(n)
    keys = np.ascontiguousarray(np.concatenate(fields, axis=1))
    _, first, inverse = np.unique(
        keys.view(np.dtype((np.void, keys.shape[1]))).ravel(), return_index=True, return_inverse=True
    )
    return first[inverse.ravel()]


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

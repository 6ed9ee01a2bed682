"""Sequences from the network's own rollouts, continued by the planner (DAgger-style).

Teacher forcing only ever shows a recurrent network the teacher's states; closed loop,
its small errors take it off that path and compound. Here the network is rolled out
on training tasks, each rollout is cut at a random step b, and the planner plans on
from the posture reached there. The new sequence is the network's own postures up to
b (fed in, not scored: they build the recurrent state the network really has there)
followed by the planner's trajectory from b to the goal (scored) — the way back from
where the network actually goes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from callosum.framework.configs import RelabelConfig, RolloutConfig
from callosum.framework.contracts import as_problems
from callosum.framework.store.cores import borrowing
from callosum.framework.drive.rollout import drive
from callosum.framework.drive.scoring import score

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Planner, Problems, Task
    from callosum.framework.drive.trajectories import Trajectories
    from callosum.framework.learn.networks import Network


@dataclass(frozen=True)
class Relabelled:
    """New training sequences, samples in order: ``lengths[i]`` samples for sequence i,
    ``scored`` False on the network's own prefix; ``problems`` one row per sequence."""

    posture: np.ndarray
    target: np.ndarray
    scored: np.ndarray
    lengths: np.ndarray
    problems: dict[str, np.ndarray]


@dataclass(frozen=True)
class Branches:
    """One relabelling round's branch points: the chosen teacher tasks that branch
    (``problems``), the network's own postures (``prefix``: its rollouts, NaN-padded)
    and the step each branches at (``branch``), and the planner's problems from there
    on (``onward``: the tasks, started at the branch posture)."""

    problems: dict[str, np.ndarray]
    prefix: np.ndarray
    branch: np.ndarray
    onward: Problems


def branch_points(
    model: Network,
    body: Body,
    task: Task,
    teacher_problems: dict[str, np.ndarray],
    rollout: RolloutConfig,
    cfg: RelabelConfig,
    *,
    settle: int,
    teacher_ids: np.ndarray,
    rng: np.random.Generator,
) -> Branches:
    """Roll the network out on ``cfg.problems`` of the teacher tasks ``teacher_ids`` and
    cut each rollout at a random step (``cfg.branch_from``: only from that fraction of
    the rollout on; ``cfg.strict``: rollouts stop only at a strict reach); rollouts cut
    at a posture out of bounds or in collision do not branch."""
    chosen = rng.choice(teacher_ids, size=min(cfg.problems, len(teacher_ids)), replace=False)
    problems = {k: v[chosen] for k, v in teacher_problems.items()}
    own, _ = drive(model, body, task, as_problems(problems), rollout, settle=settle, strict=bool(cfg.strict))
    last = own.lengths - 1
    first = 1 if cfg.branch_from is None else np.maximum(np.ceil(cfg.branch_from * last).astype(np.int64), 1)
    branch = np.minimum(rng.integers(first, np.maximum(last, 1) + 1), last)
    q = own.postures[np.arange(len(chosen)), branch]
    ok = (branch >= 1) & body.in_bounds(q) & (body.classify(q) == 0)
    rows = {k: v[ok] for k, v in problems.items()}
    prefix = own.postures[ok, : int(branch[ok].max(initial=0))]  # a copy of the steps before each branch alone
    return Branches(rows, prefix, branch[ok], as_problems({**rows, "start": q[ok]}))


def continued(
    branches: Branches, plan: Trajectories, body: Body, task: Task, *, strict: bool, target: str
) -> Relabelled | None:
    """The relabelled sequences of ``branches`` given the planner's ``plan`` from each
    branch point (one trajectory per ``branches.onward`` row): the network's own postures
    up to the branch, then the planner's way on, for the branches whose continuation
    reaches the goal (``strict``: under the strict reading); None when none does."""
    good = score(body, task, branches.onward, plan, strict).outcome == "reached"
    if not good.any():
        return None
    prefix_q, branch = branches.prefix[good], branches.branch[good]
    lengths = plan.lengths[good]
    total = branch + lengths  # samples per sequence: the network's prefix, then the planner's
    first = np.cumsum(total) - total
    out = int(total.sum())
    joints = plan.postures.shape[-1]
    posture = np.empty((out, joints), dtype=np.result_type(prefix_q.dtype, np.float32))
    teacher, scored = np.zeros((out, joints)), np.zeros(out, dtype=bool)
    seq, t = np.nonzero(np.arange(prefix_q.shape[1])[None, :] < branch[:, None])
    posture[first[seq] + t] = prefix_q[seq, t]
    row, t = np.nonzero(good[:, None] & (np.arange(plan.postures.shape[1])[None, :] < plan.lengths[:, None]))
    seq = np.cumsum(good)[row] - 1  # the planner's valid steps, in trajectory order
    at = first[seq] + branch[seq] + t
    # the teacher samples as trajectory_samples makes them (float32), without its hold steps
    posture[at] = plan.postures[row, t].astype(np.float32)
    teacher[at] = _teacher_field(plan, row, t, lengths[seq], target).astype(np.float32)
    scored[at] = True
    return Relabelled(posture, teacher, scored, total, {k: v[good] for k, v in branches.problems.items()})


def _teacher_field(plan: Trajectories, row: np.ndarray, t: np.ndarray, length: np.ndarray, target: str) -> np.ndarray:
    """The teacher output ``target`` of the planner's steps ``(row, t)`` (float64), as
    :func:`~callosum.framework.learn.datasets.trajectory_samples` computes it: the next
    step (0 at a trajectory's last) for ``delta``, p − q for ``gradient``."""
    q = plan.postures[row, t]
    if target == "delta":
        nxt = plan.postures[row, np.minimum(t + 1, plan.postures.shape[1] - 1)]
        return np.where((t == length - 1)[:, None], 0.0, nxt - q)
    if target == "gradient":
        assert plan.targets is not None, "a gradient teacher needs the planner's targets"
        return plan.targets[row, t] - q
    raise ValueError(f"unknown teacher output {target!r}: delta or gradient")


def own_rollout_sequences(
    model: Network,
    body: Body,
    task: Task,
    teacher_problems: dict[str, np.ndarray],
    planner: Planner,
    rollout: RolloutConfig,
    cfg: RelabelConfig,
    *,
    settle: int,
    target: str,
    teacher_ids: np.ndarray,
    rng: np.random.Generator,
) -> Relabelled | None:
    """Relabelled sequences for ``cfg.problems`` of the teacher tasks ``teacher_ids``
    (``target``: the teacher output field, as in the teacher data): :func:`branch_points`,
    the planner on from each, :func:`continued`; None when the planner reached the goal
    from none of the branch points."""
    branches = branch_points(
        model, body, task, teacher_problems, rollout, cfg, settle=settle, teacher_ids=teacher_ids, rng=rng
    )
    with borrowing():
        plan = planner.plan(body, task, branches.onward)
    return continued(branches, plan, body, task, strict=bool(cfg.strict), target=target)

"""Training recurrent networks through time on whole teacher trajectories.

Each minibatch is a set of trajectories, padded to the longest and masked. A sequence
is ``settle`` steps at the start posture with the target withheld (teacher output 0),
then the teacher's postures in order (teacher forcing) with the teacher's outputs as
targets, then ``hold`` steps resting at the final posture (output 0); with a training
``delay`` d, the output d steps later answers each input.
Trajectories are batched with others of similar length (little padding). The shared
epoch loop (:func:`callosum.framework.learn.loop.fit`) does the rest: early stopping on held-out
trajectories, checkpoints, resume.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np
import torch

from callosum.framework.configs import RolloutConfig, SequenceConfig, TrainingConfig
from callosum.framework.contracts import Problems, as_problems
from callosum.framework.learn.datasets import TeacherDataset
from callosum.framework.learn.relabel import Relabelled
from callosum.framework.drive.protocol import require_chained
from callosum.framework.learn.loop import Objective, TrainResult
from callosum.framework.learn.pairs import validation_trajectories
from callosum.framework.learn.phases import Relabelling, phased_training
from callosum.framework.learn.weighting import loss_weights, subset_weights

if TYPE_CHECKING:
    from callosum.framework.contracts import Planner
    from callosum.framework.learn.networks import Network

POOL = 16  # batches whose trajectories are sorted by length together
STORE_CHUNK = 1024  # trajectories encoded at a time when filling the segment store
VAL_CHUNK = 1024  # held-out sequences per validation batch


@dataclass
class SegmentStore:
    """All trajectories' segment rows, flat: inputs (float32, as batches carry them),
    targets and loss weights; trajectory i's rows start at ``starts[i]``. ``y_batch``
    and ``w_batch`` are the targets in output units and the weights as a batch carries
    them (float32), with one more row last, the padding's."""

    x: np.ndarray
    y: np.ndarray
    w: np.ndarray
    starts: np.ndarray
    y_batch: np.ndarray
    w_batch: np.ndarray


@dataclass
class Batch:
    x: torch.Tensor  # (T, B, n_inputs)
    y: torch.Tensor  # (T, B, outputs), in output units
    w: torch.Tensor  # (T, B, outputs) loss weight; 0 on padding


class TeacherSequences:
    """A teacher dataset viewed as trajectories: batches of (inputs, targets, weights).

    More sequences can be appended (:meth:`extend`): each with its own problem, and a
    per-sample ``scored`` flag (False = fed to the network but not in the loss).
    """

    def __init__(self, dataset: TeacherDataset, cfg: TrainingConfig, output_scale: float) -> None:
        self.dataset, self.cfg, self.seq = dataset, cfg, cfg.sequence or SequenceConfig()
        self.scale = output_scale
        ids = np.asarray(dataset.arrays["trajectory"])
        self.starts = np.searchsorted(ids, np.arange(dataset.n_trajectories))
        self.lengths = np.diff(np.append(self.starts, len(ids)))
        self.posture = np.asarray(dataset.arrays["posture"], dtype=float)
        self.target = np.asarray(dataset.arrays[cfg.target], dtype=float)
        self.scored = np.ones(len(ids), dtype=bool)
        self.problems = {k: np.asarray(v) for k, v in dataset.problems.items()}
        subset = self._subset(as_problems(self.problems))
        per_sample = subset if isinstance(subset, float) else subset[ids]
        self.joint_weights = self._joint_weights(as_problems(self.problems))
        self.contact_weights = self._contact_weights(self.posture)
        per_sample = per_sample * self.joint_weights[ids].mean(-1) * self.contact_weights
        # each teacher sample's unnormalised loss weight (as first built: relabelled
        # sequences added later are not in it); the loss is divided by its mean
        self.teacher_weights = loss_weights(self.target, cfg.loss_floor) * per_sample
        self.weight_scale = float(np.mean(self.teacher_weights))
        self._segments: SegmentStore | None = None

    def _subset(self, problems: Problems) -> np.ndarray | float:
        """The problems' ``training.subset_weights`` (1 without them)."""
        if not self.cfg.subset_weights:
            return 1.0
        return subset_weights(self.dataset.task, self.cfg.subset_weights, as_problems(problems))

    def _joint_weights(self, problems: Problems) -> np.ndarray:
        """(n, joints) output weights of ``sequence.idle_weight``: that weight on each joint
        whose goal angle is its start angle (an arm without a target keeps its start
        posture, so its whole way back after a detour is in the loss), 1 elsewhere."""
        n, joints = len(problems["start"]), self.target.shape[-1]
        if self.seq.idle_weight is None:
            return np.ones((n, joints))
        task, body = self.dataset.task, self.dataset.body
        idle = task.goal_postures(body, problems) == np.asarray(problems["start"])  # NaN goals: False
        return np.where(idle, self.seq.idle_weight, 1.0)

    def _contact_weights(self, posture: np.ndarray) -> np.ndarray:
        """(n,) loss weights of ``sequence.near_contact`` on teacher samples (1 without it)."""
        near = self.seq.near_contact
        if near is None:
            return np.ones(len(posture))
        return 1.0 + near.gain * np.exp(-self.dataset.body.clearance(posture) / near.scale)

    def __len__(self) -> int:
        return len(self.lengths)

    def extend(self, new: Relabelled) -> np.ndarray:
        """Append sequences (samples in order, ``new.lengths`` each); returns their ids."""
        posture, target, scored, lengths, problems = new.posture, new.target, new.scored, new.lengths, new.problems
        ids = np.arange(len(self), len(self) + len(lengths))
        self.starts = np.concatenate([self.starts, len(self.posture) + np.cumsum(lengths) - lengths])
        self.lengths = np.concatenate([self.lengths, lengths])
        self.posture = np.concatenate([self.posture, posture])
        self.target = np.concatenate([self.target, target])
        self.scored = np.concatenate([self.scored, scored])
        self.problems = {k: np.concatenate([v, problems[k]]) for k, v in self.problems.items()}
        self.joint_weights = np.concatenate([self.joint_weights, self._joint_weights(as_problems(problems))])
        self.contact_weights = np.concatenate([self.contact_weights, self._contact_weights(posture)])
        self._segments = None  # filled again, with the new sequences, on the next batch
        return ids

    @property
    def chain(self) -> int:
        """Trajectories per training sequence: 1, or ``sequence.chain`` consecutive ones."""
        return self.seq.chain or 1

    @property
    def n_units(self) -> int:
        """Training sequences: trajectories, or whole chains of them."""
        return len(self) // self.chain

    def unit_lengths(self, units: np.ndarray) -> np.ndarray:
        members = units[:, None] * self.chain + np.arange(self.chain)[None, :]
        return self.lengths[members].sum(axis=1)

    def batch(self, units: np.ndarray, rng: np.random.Generator | None = None) -> Batch:
        """The padded batch of these sequences (trajectories, or chains of them fed one
        after another, the state carried on); ``rng`` draws the posture-input offset."""
        seq = self.seq
        if self.chain == 1 and seq.delay == 0 and not (rng is not None and seq.noise > 0):
            return self._gathered(units)
        return self._padded(units, rng)

    def _padded(self, units: np.ndarray, rng: np.random.Generator | None) -> Batch:
        """:meth:`batch`, every case: each chained movement's segment, the lag steps, then
        time-major."""
        seq = self.seq
        parts = [self._segment(units * self.chain + j, rng, settle=j == 0) for j in range(self.chain)]
        x, y, w = (np.concatenate(p, axis=1) for p in zip(*parts))
        x = np.concatenate([x, np.repeat(x[:, -1:], seq.delay, axis=1)], 1)  # inputs go on while the answer lags
        y = np.concatenate([np.zeros((len(units), seq.delay, y.shape[-1])), y], 1)
        # the lag steps ask for stillness, weighted like any zero target
        lag = np.full((len(units), seq.delay, w.shape[-1]), 1.0 / self.cfg.loss_floor**2 / self.weight_scale)
        w = np.concatenate([lag, w], 1)
        as_time_major = lambda a: torch.from_numpy(np.ascontiguousarray(np.swapaxes(a, 0, 1), dtype=np.float32))  # noqa: E731
        return Batch(as_time_major(x), as_time_major(y / self.scale), as_time_major(w))

    def _gathered(self, units: np.ndarray) -> Batch:
        """:meth:`batch` of single movements without lag or posture noise (most
        trainings), gathered from :meth:`_store` straight into time-major order: the
        same values and dtypes as the general path's padding, concatenations and
        transposes, without their copies (tests/test_recurrent.py)."""
        store, seq = self._store(), self.seq
        n = self.lengths[units] + seq.hold + seq.settle
        steps = np.arange(int(n.max()))[:, None]
        rows = store.starts[units][None, :] + np.minimum(steps, n[None, :] - 1)  # (T, B)
        or_padding = np.where(steps < n[None, :], rows, len(store.y_batch) - 1)  # past its end: the padding row
        # np.take: C-ordered (T, B, ·) like fancy indexing, and faster (bench/README.md)
        gather = lambda a, at: torch.from_numpy(np.take(a, at, axis=0))  # noqa: E731
        return Batch(gather(store.x, rows), gather(store.y_batch, or_padding), gather(store.w_batch, or_padding))

    def _segment(
        self, trajectories: np.ndarray, rng: np.random.Generator | None, settle: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Inputs, targets and loss weights (B, T, ·) of one movement per sequence: the
        settle steps (if asked), the teacher's postures, then ``hold`` steps at the end.
        Shorter trajectories wait at their final posture, unscored, for the longest.
        Without posture noise these never change, so they come from :meth:`_store`."""
        if rng is not None and self.seq.noise > 0:
            return self._computed(trajectories, rng, settle)
        return self._stored(trajectories, settle)

    def _store(self) -> SegmentStore:
        """Every trajectory's settle, teacher and hold rows, computed once (in chunks of
        similar length) and kept flat: a minibatch is then one gather, not a re-encoding.
        Bit for bit the rows :meth:`_computed` gives (each row depends on itself alone)."""
        if self._segments is None:
            order = np.argsort(self.lengths, kind="stable")
            rows = self.seq.settle + self.lengths + self.seq.hold
            offsets = np.concatenate([[0], np.cumsum(rows[order])])
            parts = []
            for lo in range(0, len(order), STORE_CHUNK):
                chunk = order[lo : lo + STORE_CHUNK]
                x, y, w = self._computed(chunk, None, settle=True)
                kept = np.arange(x.shape[1])[None, :] < rows[chunk, None]
                parts.append((x[kept].astype(np.float32), y[kept], w[kept]))
            x, y, w = (np.concatenate(p) for p in zip(*parts))
            starts = np.empty(len(order), dtype=np.int64)
            starts[order] = offsets[:-1]
            self._segments = SegmentStore(x, y, w, starts, *self._batch_rows(y, w))
        return self._segments

    def _batch_rows(self, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:class:`SegmentStore`'s ``y_batch`` and ``w_batch``: each row as the general
        path makes it (float64, the targets divided by the output scale, then float32),
        and the padding's row last (its 0 divided alike)."""
        wide = lambda a: np.concatenate([a.astype(np.result_type(a.dtype, np.float64)), np.zeros((1, a.shape[1]))])  # noqa: E731
        return (wide(y) / self.scale).astype(np.float32), wide(w).astype(np.float32)

    def _stored(self, trajectories: np.ndarray, settle: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_computed`'s padded segment, gathered from :meth:`_store`."""
        store, seq = self._store(), self.seq
        skip = 0 if settle else seq.settle
        n = self.lengths[trajectories] + seq.hold + (seq.settle - skip)
        steps = np.arange(int(n.max()))
        padding = steps[None, :] >= n[:, None]
        rows = store.starts[trajectories, None] + skip + np.minimum(steps[None, :], n[:, None] - 1)
        x, y, w = (np.take(a, rows, axis=0) for a in (store.x, store.y, store.w))  # as a[rows]
        return x, np.where(padding[..., None], 0.0, y), np.where(padding[..., None], 0.0, w)

    def _computed(
        self, trajectories: np.ndarray, rng: np.random.Generator | None, settle: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_segment` from the teacher's arrays (and the posture offsets of ``rng``)."""
        seq, task, body = self.seq, self.dataset.task, self.dataset.body
        lengths = self.lengths[trajectories]
        steps = np.arange(int(lengths.max()) + seq.hold)
        moving = steps[None, :] < lengths[:, None]
        valid = steps[None, :] < lengths[:, None] + seq.hold  # then held at the final posture
        rows = self.starts[trajectories][:, None] + np.minimum(steps[None, :], lengths[:, None] - 1)
        q, y = self.posture[rows], np.where(moving[..., None], self.target[rows], 0.0)
        valid &= self.scored[rows] | ~moving
        if rng is not None and seq.noise > 0:
            offset = self._offsets(rng, q.shape)
            q, y = q + offset, np.where(valid[..., None], y - offset, 0.0)
        problems = as_problems({k: v[trajectories] for k, v in self.problems.items()})
        subset = self._subset(problems)
        x = task.encode(body, q, problems)
        near = np.where(moving, self.contact_weights[rows], 1.0)  # teacher steps only; hold steps weigh 1
        if settle:
            start = np.repeat(self.posture[self.starts[trajectories]][:, None], seq.settle, axis=1)
            x = np.concatenate([task.encode(body, start, task.withheld(problems)), x], 1)
            y = np.concatenate([np.zeros((len(trajectories), seq.settle, y.shape[-1])), y], 1)
            valid = np.concatenate([np.ones((len(trajectories), seq.settle), dtype=bool), valid], 1)
            near = np.concatenate([np.ones((len(trajectories), seq.settle)), near], 1)
        w = loss_weights(y, self.cfg.loss_floor) / self.weight_scale
        w = w * (valid if isinstance(subset, float) else valid * subset[:, None]) * near
        return x, y, w[..., None] * self.joint_weights[trajectories][:, None, :]

    def _offsets(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """AR(1) offsets, 0 at the start posture, drifting with stationary sd ``noise``."""
        rho, sd = self.seq.noise_correlation, self.seq.noise
        kicks = rng.normal(0.0, sd * np.sqrt(1 - rho**2), size=shape)
        out = np.zeros(shape)
        for t in range(1, shape[1]):
            out[:, t] = rho * out[:, t - 1] + kicks[:, t]
        return out

    def batches(self, trajectories: np.ndarray, generator: torch.Generator) -> list[np.ndarray]:
        """Shuffled minibatches of sequences (trajectories or chains) of similar length."""
        size = self.seq.batch
        order = trajectories[torch.randperm(len(trajectories), generator=generator).numpy()]
        groups: list[np.ndarray] = []
        for lo in range(0, len(order), size * POOL):
            pool = order[lo : lo + size * POOL]
            pool = pool[np.argsort(self.unit_lengths(pool), kind="stable")]
            groups += [pool[i : i + size] for i in range(0, len(pool), size)]
        return [groups[i] for i in torch.randperm(len(groups), generator=generator).tolist()]


def sequence_loss(model: torch.nn.Module, batch: Batch) -> torch.Tensor:
    out, _ = model.run(batch.x, model.initial_state(batch.x.shape[1]))  # type: ignore[operator]  # nn.Module types attributes as Tensor | Module
    return (batch.w * (out - batch.y) ** 2).sum() / (batch.w.gt(0).any(-1).sum() * batch.y.shape[-1])


def train_sequences(
    model: Network,
    dataset: TeacherDataset,
    cfg: TrainingConfig,
    checkpoint: Path,
    seed: int,
    on_epoch: Callable[[int, float], bool] | None = None,
    planner: Planner | None = None,
    rollout: RolloutConfig | None = None,
) -> TrainResult:
    """Backpropagation through time over teacher trajectories (see :func:`fit`), then,
    with ``sequence.relabel``, rounds on the network's own rollouts continued by
    ``planner`` (:mod:`callosum.framework.learn.relabel`). Each phase's result is kept beside
    ``checkpoint`` until training ends, so an interrupted run resumes phase by phase."""
    data = TeacherSequences(dataset, cfg, float(model.output_scale))
    if data.chain > 1:
        require_chained(dataset.body, dataset.task, as_problems(data.problems), "training.sequence.chain")
    generator = torch.Generator().manual_seed(seed)
    is_val = validation_trajectories(data.n_units, cfg.validation, generator).numpy()
    teacher_ids, val_ids = np.flatnonzero(~is_val), np.flatnonzero(is_val)

    # the held-out batches never change (relabelling adds training sequences only): built once
    val_batches = [data.batch(val_ids[i : i + VAL_CHUNK]) for i in range(0, len(val_ids), VAL_CHUNK)]

    @torch.no_grad()
    def validate() -> float:
        return sum(float(sequence_loss(model, b)) * b.x.shape[1] for b in val_batches) / len(val_ids)

    def objective(train_ids: np.ndarray) -> Objective:
        def epoch(optimizer: torch.optim.Optimizer, generator: torch.Generator, number: int) -> float:
            rng = np.random.default_rng([seed, len(train_ids), number])
            total = weight = 0.0
            for ids in data.batches(train_ids, generator):
                loss = sequence_loss(model, data.batch(ids, rng))
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), data.seq.clip)
                optimizer.step()
                total, weight = total + loss.item() * len(ids), weight + len(ids)
            return total / weight

        steps = int(
            (data.unit_lengths(train_ids) + data.seq.settle + data.seq.delay + data.chain * data.seq.hold).sum()
        )
        return Objective(epoch, validate, steps)

    train_ids = teacher_ids

    def grow(new: Relabelled) -> int:
        nonlocal train_ids
        extra = data.extend(new)
        train_ids = np.concatenate([train_ids, extra])
        return len(extra)

    return phased_training(
        model,
        lambda: objective(train_ids),
        grow,
        cfg,
        Relabelling(
            data.seq.relabel,
            dataset,
            planner,
            rollout,
            teacher_ids,
            seed,
            settle=data.seq.settle,
            field="training.sequence.relabel",
            val_ids=val_ids,
        ),
        checkpoint,
        generator,
        on_epoch,
    )

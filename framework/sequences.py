"""Training recurrent networks through time on whole teacher trajectories.

Each minibatch is a set of trajectories, padded to the longest and masked. A sequence
is ``settle`` steps at the start posture with the target withheld (teacher output 0),
then the teacher's postures in order (teacher forcing) with the teacher's outputs as
targets, then ``hold`` steps resting at the final posture (output 0); with a training
``delay`` d, the output d steps later answers each input.
Trajectories are batched with others of similar length (little padding). The shared
epoch loop (:func:`framework.training.fit`) does the rest: early stopping on held-out
trajectories, checkpoints, resume.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from framework.configs import SequenceConfig, TrainingConfig
from framework.datasets import TeacherDataset
from framework.training import Objective, TrainResult, fit, validation_trajectories

POOL = 16  # batches whose trajectories are sorted by length together


@dataclass
class Batch:
    x: torch.Tensor  # (T, B, n_inputs)
    y: torch.Tensor  # (T, B, outputs), in output units
    w: torch.Tensor  # (T, B) loss weight; 0 on padding

    @property
    def steps(self) -> int:
        return int(self.x.shape[0] * self.x.shape[1])


class TeacherSequences:
    """A teacher dataset viewed as trajectories: batches of (inputs, targets, weights)."""

    def __init__(self, dataset: TeacherDataset, cfg: TrainingConfig, output_scale: float) -> None:
        self.dataset, self.cfg, self.seq = dataset, cfg, cfg.sequence or SequenceConfig()
        self.scale = output_scale
        ids = np.asarray(dataset.arrays["trajectory"])
        self.starts = np.searchsorted(ids, np.arange(dataset.n_trajectories))
        self.lengths = np.diff(np.append(self.starts, len(ids)))
        self.posture = np.asarray(dataset.arrays["posture"], dtype=float)
        self.target = np.asarray(dataset.arrays[cfg.target], dtype=float)
        norms = np.linalg.norm(self.target, axis=1)
        self.weight_scale = float(np.mean(1.0 / np.maximum(norms, cfg.loss_floor) ** 2))

    def batch(self, trajectories: np.ndarray, rng: np.random.Generator | None = None) -> Batch:
        """The padded batch of these trajectories; ``rng`` draws the posture-input offset."""
        seq, task, body = self.seq, self.dataset.task, self.dataset.body
        lengths = self.lengths[trajectories]
        steps = np.arange(int(lengths.max()) + seq.hold)
        moving = steps[None, :] < lengths[:, None]
        valid = steps[None, :] < lengths[:, None] + seq.hold  # then held at the final posture
        rows = self.starts[trajectories][:, None] + np.minimum(steps[None, :], lengths[:, None] - 1)
        q, y = self.posture[rows], np.where(moving[..., None], self.target[rows], 0.0)
        if rng is not None and seq.noise > 0:
            offset = self._offsets(rng, q.shape)
            q, y = q + offset, np.where(valid[..., None], y - offset, 0.0)
        problems = {k: v[trajectories] for k, v in self.dataset.problems.items()}
        start = np.repeat(self.posture[self.starts[trajectories]][:, None], seq.settle, axis=1)
        x = np.concatenate([task.encode(start, task.withheld(problems), body), task.encode(q, problems, body)], 1)
        x = np.concatenate([x, np.repeat(x[:, -1:], seq.delay, axis=1)], 1)  # inputs go on while the answer lags
        n, lead = len(trajectories), seq.delay + seq.settle
        y = np.concatenate([np.zeros((n, lead, y.shape[-1])), y], 1)
        w = 1.0 / np.maximum(np.linalg.norm(y, axis=-1), self.cfg.loss_floor) ** 2 / self.weight_scale
        w = w * np.concatenate([np.ones((n, lead), dtype=bool), valid], 1)
        as_time_major = lambda a: torch.from_numpy(np.ascontiguousarray(np.swapaxes(a, 0, 1), dtype=np.float32))  # noqa: E731
        return Batch(as_time_major(x), as_time_major(y / self.scale), as_time_major(w))

    def _offsets(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """AR(1) offsets, 0 at the start posture, drifting with stationary sd ``noise``."""
        rho, sd = self.seq.noise_correlation, self.seq.noise
        kicks = rng.normal(0.0, sd * np.sqrt(1 - rho**2), size=shape)
        out = np.zeros(shape)
        for t in range(1, shape[1]):
            out[:, t] = rho * out[:, t - 1] + kicks[:, t]
        return out

    def batches(self, trajectories: np.ndarray, generator: torch.Generator) -> list[np.ndarray]:
        """Shuffled minibatches of trajectories of similar length."""
        size = self.seq.batch
        order = trajectories[torch.randperm(len(trajectories), generator=generator).numpy()]
        groups: list[np.ndarray] = []
        for lo in range(0, len(order), size * POOL):
            pool = order[lo:lo + size * POOL]
            pool = pool[np.argsort(self.lengths[pool], kind="stable")]
            groups += [pool[i:i + size] for i in range(0, len(pool), size)]
        return [groups[i] for i in torch.randperm(len(groups), generator=generator).tolist()]


def sequence_loss(model: torch.nn.Module, batch: Batch) -> torch.Tensor:
    out, _ = model.run(batch.x, model.initial_state(batch.x.shape[1]))
    return (batch.w[..., None] * (out - batch.y) ** 2).sum() / (batch.w.gt(0).sum() * batch.y.shape[-1])


def train_sequences(
    model: torch.nn.Module, dataset: TeacherDataset, cfg: TrainingConfig, checkpoint: Path, seed: int,
    on_epoch: Callable[[int, float], bool] | None = None,
) -> TrainResult:
    """Backpropagation through time over teacher trajectories (see :func:`fit`)."""
    data = TeacherSequences(dataset, cfg, float(model.output_scale))
    generator = torch.Generator().manual_seed(seed)
    is_val = validation_trajectories(dataset.n_trajectories, cfg.validation, generator).numpy()
    train_ids, val_ids = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    steps = int((data.lengths[train_ids] + data.seq.settle + data.seq.delay + data.seq.hold).sum())

    def epoch(optimizer: torch.optim.Optimizer, generator: torch.Generator, number: int) -> float:
        rng = np.random.default_rng([seed, number])
        total = weight = 0.0
        for ids in data.batches(train_ids, generator):
            batch = data.batch(ids, rng)
            loss = sequence_loss(model, batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), data.seq.clip)
            optimizer.step()
            total, weight = total + loss.item() * len(ids), weight + len(ids)
        return total / weight

    @torch.no_grad()
    def validate() -> float:
        chunks = [val_ids[i:i + 1024] for i in range(0, len(val_ids), 1024)]
        return sum(float(sequence_loss(model, data.batch(ids))) * len(ids) for ids in chunks) / len(val_ids)

    return fit(model, Objective(epoch, validate, steps), cfg, checkpoint, generator, on_epoch)

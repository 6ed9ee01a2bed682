"""The seeds of one row of recurrent networks trained together through time (issue 31):
:func:`train_sequences_ensemble` trains S networks of one architecture on one teacher
set as one batched model in one process, each seed exactly as
:func:`~callosum.framework.learn.sequences.train_sequences` trains it alone (without
relabelling rounds) up to float rounding:

- its own initial weights (the models as built), its own validation split and batch
  order (its own ``torch.Generator``, seeded and drawn from as ``train_sequences`` and
  :func:`~callosum.framework.learn.loop.fit` draw), its own posture-noise draws;
- its own minibatches, bit for bit ``TeacherSequences.batch``'s (one teacher view and
  segment store serve every seed), so settle / hold / delay steps, chains, idle
  weights, subset weights and near-contact weights are the serial ones;
- its own gradient-norm clip, optimizer state, lr decay and weight average
  (:mod:`.ensemble_optim`), its own early stopping, kept weights and curves
  (:mod:`.ensemble_loop`).

Every step each live seed takes its own next minibatch, in its own shape: a seed whose
minibatch is shorter (fewer steps or fewer sequences) is not padded into the others'
products, and a seed that has stopped has no minibatch (a gradient of 0; the optimizer
and the average skip it) — masked, never dropped.
:class:`~.ensemble_bptt.RecurrenceKernel` computes every seed's loss and gradient at
once, the steps through time of all seeds as one grouped product. At the end each
seed's kept weights are loaded back into its own network (:func:`.ensemble.finish`).

Each seed's weights, curves and kept epoch come out bit for bit those of
``train_sequences`` on this machine (the products are the serial ones; see
:mod:`.ensemble_bptt` for where that rests on the BLAS), so an ensemble of one seed
and the same seed among others train alike too (tests/test_ensemble_sequences.py).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence, cast

import numpy as np
import torch

from callosum.framework.configs import TrainingConfig
from callosum.framework.contracts import as_problems
from callosum.framework.drive.protocol import require_chained
from callosum.framework.learn.datasets import TeacherDataset
from callosum.framework.learn.ensemble import finish, param_groups
from callosum.framework.learn.ensemble_bptt import RecurrenceKernel
from callosum.framework.learn.ensemble_kernels import pack
from callosum.framework.learn.ensemble_loop import epoch_loop
from callosum.framework.learn.ensemble_optim import StackedAverage, StackedOptimizer
from callosum.framework.learn.loop import TrainResult
from callosum.framework.learn.networks import Network
from callosum.framework.learn.pairs import validation_trajectories
from callosum.framework.learn.sequences import VAL_CHUNK, Batch, TeacherSequences


def _refusal(cfg: TrainingConfig, models: Sequence[Network]) -> tuple[type[Exception], str] | None:
    """What :func:`train_sequences_ensemble` would raise for these, or None."""
    if not models:
        return ValueError, "no networks to train"
    if cfg.sequence is None or not all(m.recurrent for m in models):
        return ValueError, "not recurrent networks trained through time (training.sequence): use train_pairs_ensemble"
    if cfg.sequence.relabel is not None:
        return NotImplementedError, "training.sequence.relabel: the ensemble has no relabelling rounds"
    if cfg.select is not None:
        return NotImplementedError, "training.select: the ensemble keeps epochs by validation loss"
    if any(getattr(m, "auxiliary_targets", None) is not None for m in models):
        return NotImplementedError, "auxiliary losses: the ensemble trains the movement loss alone"
    reason = RecurrenceKernel.reason(models)
    return None if reason is None else (ValueError, reason)


def sequences_ensemble_reason(cfg: TrainingConfig, models: Sequence[Network]) -> str | None:
    """Why these networks cannot train as one ensemble under ``cfg`` (None: they can), so
    that a caller can train them one by one with ``train_sequences`` instead."""
    refusal = _refusal(cfg, models)
    return None if refusal is None else refusal[1]


def loss_scale(batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    """``sequence_loss``'s denominator (scored steps · outputs, an integer tensor) and
    the gradient's scale autograd derives from it (1 / that, float32)."""
    count = batch.w.gt(0).any(-1).sum() * batch.y.shape[-1]
    return count, torch.ones((), device=count.device) / count


def on(batch: Batch, device: torch.device) -> Batch:
    """The batch on ``device`` (assembled on the CPU, as serial training assembles it)."""
    return batch if device.type == "cpu" else Batch(batch.x.to(device), batch.y.to(device), batch.w.to(device))


class Validation:
    """Each seed's validation loss as ``train_sequences`` computes it: ``sequence_loss``
    of each chunk of its held-out sequences, averaged weighted by the chunks' sizes; the
    chunks (every seed's i-th run together) are built once."""

    def __init__(self, data: TeacherSequences, val_ids: list[np.ndarray], device: torch.device) -> None:
        self.n = [len(v) for v in val_ids]
        self.chunks = [
            [on(data.batch(v[lo : lo + VAL_CHUNK]), device) if lo < len(v) else None for v in val_ids]
            for lo in range(0, max(self.n), VAL_CHUNK)
        ]

    def __call__(self, kernel: RecurrenceKernel, weights: torch.Tensor) -> list[float]:
        totals = [0.0] * len(self.n)
        for chunk in self.chunks:
            outs = kernel.outputs(weights, [None if b is None else b.x for b in chunk])
            for s, (b, out) in enumerate(zip(chunk, outs)):
                if b is not None and out is not None:
                    loss = (b.w * (out - b.y) ** 2).sum() / loss_scale(b)[0]
                    totals[s] += float(loss) * b.x.shape[1]  # train_sequences: Σ float(loss) · sequences
        return [t / n for t, n in zip(totals, self.n)]


def clip_norms_(kernel: RecurrenceKernel, grad: torch.Tensor, max_norm: float) -> None:
    """``torch.nn.utils.clip_grad_norm_`` of each seed's gradient (S, P), in place: the
    norm of the parameters' norms, each row scaled by min(1, max_norm / (norm + 1e-6))."""
    views = kernel.views(grad).values()
    norms = torch.stack([torch.linalg.vector_norm(v, dim=tuple(range(1, v.dim()))) for v in views], 1)
    total = torch.linalg.vector_norm(norms, dim=1)
    coef = torch.clamp((total + 1e-6).reciprocal() * max_norm, max=1.0)  # max_norm / t is t.reciprocal() · max_norm
    grad.mul_(coef[:, None])


def train_epoch(
    kernel: RecurrenceKernel,
    data: TeacherSequences,
    plans: dict[int, list[np.ndarray]],
    rngs: dict[int, np.random.Generator],
    flat: torch.Tensor,
    optimizer: StackedOptimizer,
    average: StackedAverage | None,
) -> list[float]:
    """One epoch's minibatch steps of the seeds in ``plans`` (each its own minibatches,
    in its order); each seed's mean training loss."""
    n_seeds, device = flat.shape[0], flat.device
    running = [torch.zeros((), dtype=torch.float64, device=device) for _ in range(n_seeds)]
    for k in range(max(len(p) for p in plans.values())):
        stepping = [s for s, p in plans.items() if k < len(p)]
        batches = {s: on(data.batch(plans[s][k], rngs[s]), device) for s in stepping}
        counts = {s: loss_scale(b) for s, b in batches.items()}
        parts = [(b.x, b.y, b.w, counts[s][1]) if (b := batches.get(s)) is not None else None for s in range(n_seeds)]
        sums, grad = kernel.sums_and_grad(flat, parts)
        clip_norms_(kernel, grad, data.seq.clip)
        mask = None if len(stepping) == n_seeds else stepping
        optimizer.step(flat, grad, mask)
        if average is not None:
            average.update(flat, mask)
        for s in stepping:  # train_sequences: Σ loss.item() · len(ids)
            running[s] += (cast(torch.Tensor, sums[s]) / counts[s][0]).double() * len(plans[s][k])
    total = [float(r) for r in running]
    units = {s: sum(len(ids) for ids in p) for s, p in plans.items()}
    return [total[s] / max(1, units.get(s, 0)) for s in range(n_seeds)]


def train_sequences_ensemble(
    models: Sequence[Network],
    dataset: TeacherDataset,
    cfg: TrainingConfig,
    seeds: list[int],
    checkpoint: Path | None = None,
    on_epoch: Callable[[int, int, float], bool] | None = None,
    device: str | torch.device = "cpu",
) -> list[TrainResult]:
    """Train ``models[i]`` with seed ``seeds[i]`` (each as ``train_sequences(models[i],
    dataset, cfg, _, seeds[i])`` would, without relabelling) all at once; each model ends
    holding its kept weights. ``checkpoint``: the ensemble's, written after every epoch
    and removed at the end; training resumes from it (same config and seeds).
    ``on_epoch(i, epoch, seconds)`` may stop seed i (returning True); ``device``: where
    the stacked weights and minibatches live (the draws and the assembly stay on the CPU).
    What it cannot train it refuses (:func:`sequences_ensemble_reason`)."""
    if len(models) != len(seeds):
        raise ValueError(f"{len(models)} models for {len(seeds)} seeds")
    refusal = _refusal(cfg, models)
    if refusal is not None:
        raise refusal[0](refusal[1])
    device = torch.device(device)
    for m in models:
        m.train()  # as fit does before each epoch
    data = TeacherSequences(dataset, cfg, float(models[0].output_scale))
    if data.chain > 1:
        require_chained(dataset.body, dataset.task, as_problems(data.problems), "training.sequence.chain")
    generators = [torch.Generator().manual_seed(seed) for seed in seeds]
    held_out = [validation_trajectories(data.n_units, cfg.validation, g).numpy() for g in generators]
    train_ids = [np.flatnonzero(~v) for v in held_out]
    kernel = RecurrenceKernel(models).to(device)
    group, lrs = param_groups(models, cfg, kernel)
    flat = pack(kernel, models).to(device)
    optimizer = StackedOptimizer(cfg.optimizer, len(models), group.to(device), lrs, cfg.momentum)
    average = None if cfg.average is None else StackedAverage(flat, cfg.average)
    validation = Validation(data, [np.flatnonzero(v) for v in held_out], device)

    def epoch(live: list[int], number: int) -> list[float]:
        plans = {s: data.batches(train_ids[s], generators[s]) for s in live}
        rngs = {s: np.random.default_rng([seeds[s], len(train_ids[s]), number]) for s in live}
        return train_epoch(kernel, data, plans, rngs, flat, optimizer, average)

    config = {"training": cfg.model_dump(mode="json"), "seeds": list(seeds), "kernel": kernel.name}
    best, states = epoch_loop(
        flat, optimizer, average, cfg, epoch, lambda w: validation(kernel, w), generators, config, checkpoint, on_epoch
    )
    seq = data.seq
    samples = [int((data.unit_lengths(t) + seq.settle + seq.delay + data.chain * seq.hold).sum()) for t in train_ids]
    return finish(models, kernel, best, states, samples, checkpoint)

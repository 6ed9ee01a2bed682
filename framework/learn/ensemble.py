"""The seeds of one row trained together (issue 31): :func:`train_pairs_ensemble` trains
S stateless networks on one teacher set as one batched model in one process, each seed
exactly as :func:`~callosum.framework.learn.training.train_pairs` trains it alone
(without relabelling rounds) up to float rounding:

- its own initial weights (the models as built), its own pairs (its goal samples and
  loss weights, bit for bit :func:`~callosum.framework.learn.pairs.dataset_tensors`'
  with its seed), its own
  validation split and data order (its own ``torch.Generator``, seeded and drawn from
  as ``train_pairs`` and :func:`~callosum.framework.learn.loop.fit` draw);
- its own optimizer state, step count and weight average (:mod:`.ensemble_optim`: the
  arithmetic of ``torch.optim.Adam`` / ``SGD`` and ``AveragedModel`` on stacked rows),
  its own early stopping, best weights, curves and kept epoch.

The seeds' weights are the rows of one flat (S, P) tensor; a kernel
(:mod:`.ensemble_kernels`) computes every seed's minibatch loss and gradient at once.
Seeds share the batch shape (S, batch_size): a seed whose epoch has fewer minibatches
(fewer rows), whose last minibatch is short, or that has stopped is masked — its rows
weigh 0, its loss scale is 0 and the optimizer and average skip it — never dropped.
The teacher set's rows are stored once; only each seed's goal samples and loss weights
are its own. At the end each seed's kept weights are loaded back into its own network,
which is then stored exactly as a serial run's (:func:`.ensemble_runs.train_row`).

Only the matmuls' summation order differs from serial training (tests/test_ensemble.py
holds the weights to rtol 1e-4; they differ by ~1e-7). ``train_seconds`` of a seed is its share of
each epoch's wall time (the epoch's time over the seeds that trained in it), so the
seeds' times add up to the ensemble's.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import torch

from callosum.framework.configs import TrainingConfig
from callosum.framework.contracts import as_problems
from callosum.framework.learn.auxiliary import auxiliary_targets
from callosum.framework.learn.checkpoints import discard_checkpoint, latest_checkpoint, save_checkpoint
from callosum.framework.learn.datasets import TeacherDataset
from callosum.framework.learn.ensemble_kernels import Kernel, make_kernel, pack, trainable_names
from callosum.framework.learn.ensemble_optim import StackedAverage, StackedOptimizer
from callosum.framework.learn.loop import TrainResult, make_optimizer
from callosum.framework.learn.networks import Network
from callosum.framework.learn.pairs import ENCODE_CHUNK, goal_samples, split_by_trajectory
from callosum.framework.learn.weighting import loss_weights, subset_weights
from callosum.framework.progress import console, progress_bar

VALIDATION_CHUNK = 65536  # rows per seed per validation forward, as weighting.mean_loss
GATHER_STEPS = 32  # minibatches gathered at once (6 seeds × 32 × 1,024 rows × 12 floats: 9 MB)


@dataclass
class EnsembleRows:
    """Every seed's pairs in shared tensors: ``xy`` holds each row's input and scaled
    teacher output side by side (one gather per minibatch), first the teacher set's rows
    0 … n−1 (the same for every seed), then each seed's goal samples; ``w`` each seed's
    loss weights, seed after seed (each normalised by its own mean). ``train``/``val``:
    each seed's rows in its own numbering (that of its ``dataset_tensors``)."""

    xy: torch.Tensor
    n_inputs: int
    w: torch.Tensor
    n: int
    x_offset: list[int]
    w_offset: list[int]
    train: list[torch.Tensor]
    val: list[torch.Tensor]

    def x_index(self, s: int, local: torch.Tensor) -> torch.Tensor:
        return torch.where(local < self.n, local, local + (self.x_offset[s] - self.n))

    def w_index(self, s: int, local: torch.Tensor) -> torch.Tensor:
        return local + self.w_offset[s]

    def to(self, device: torch.device) -> EnsembleRows:
        self.xy, self.w = self.xy.to(device), self.w.to(device)
        return self


def seed_pairs(
    dataset: TeacherDataset, cfg: TrainingConfig, output_scale: float, seeds: list[int]
) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """:func:`~callosum.framework.learn.pairs.dataset_tensors` of every seed, the teacher
    set encoded once: yields the teacher rows' ``(x, y)`` with the first seed's, then
    each seed's goal-sample rows ``(x, y)`` and all its weights ``w`` (bit for bit
    dataset_tensors', tests/test_ensemble.py)."""
    n = len(dataset)
    x = torch.empty((n, dataset.task.n_inputs), dtype=torch.float32)
    for lo in range(0, n, ENCODE_CHUNK):
        x[lo : min(lo + ENCODE_CHUNK, n)] = torch.from_numpy(dataset.inputs(slice(lo, min(lo + ENCODE_CHUNK, n))))
    raw = np.asarray(dataset.arrays[cfg.target], dtype=np.float32)
    traj = np.asarray(dataset.arrays["trajectory"], dtype=np.int64)
    per_problem = None
    if cfg.subset_weights:
        per_problem = subset_weights(dataset.task, cfg.subset_weights, as_problems(dataset.problems))

    def weights(raw: np.ndarray, traj: np.ndarray) -> np.ndarray:
        w = loss_weights(raw, cfg.loss_floor)  # row by row: the teacher rows' part is computed once
        return w if per_problem is None else (w * per_problem[traj]).astype(np.float32)

    teacher = weights(raw, traj)
    yield x, torch.from_numpy(raw / output_scale), torch.empty(0)
    for seed in seeds:
        extra = goal_samples(dataset, cfg, seed) if cfg.goal_samples else None
        ex_x, ex_raw, w = torch.empty((0, x.shape[1])), np.empty((0, raw.shape[1]), np.float32), teacher
        if extra is not None:
            problems = {k: v[extra["trajectory"]] for k, v in dataset.problems.items()}
            encoded = dataset.task.encode(dataset.body, extra["posture"], as_problems(problems))
            ex_x = torch.from_numpy(encoded.astype(np.float32))
            ex_raw = extra[cfg.target].astype(np.float32)
            w = np.concatenate([teacher, weights(ex_raw, extra["trajectory"])])
        tensor = torch.from_numpy(w)
        yield ex_x, torch.from_numpy(ex_raw / output_scale), tensor / float(tensor.mean())


def ensemble_rows(
    dataset: TeacherDataset, cfg: TrainingConfig, output_scale: float, seeds: list[int]
) -> tuple[EnsembleRows, list[torch.Generator]]:
    """The seeds' pairs and splits, and each seed's generator as the split left it."""
    n = len(dataset)
    parts = seed_pairs(dataset, cfg, output_scale, seeds)
    x, y, _ = next(parts)
    xys, ws = [torch.cat([x, y], dim=1)], list[torch.Tensor]()
    x_offset, w_offset, train, val, generators = list[int](), list[int](), [], [], []
    for seed, (ex_x, ex_y, w) in zip(seeds, parts):
        x_offset.append(sum(len(t) for t in xys))
        w_offset.append(sum(len(t) for t in ws))
        xys.append(torch.cat([ex_x, ex_y], dim=1))
        ws.append(w)
        generator = torch.Generator().manual_seed(seed)
        train_rows, val_rows = split_by_trajectory(dataset, cfg.validation, generator)
        train.append(torch.cat([train_rows, torch.arange(n, n + len(ex_x))]))  # goal samples: training only
        val.append(val_rows)
        generators.append(generator)
    rows = EnsembleRows(torch.cat(xys), x.shape[1], torch.cat(ws), n, x_offset, w_offset, train, val)
    return rows, generators


def check_ensemble(models: Sequence[Network], dataset: TeacherDataset, cfg: TrainingConfig, seeds: list[int]) -> None:
    """What an ensemble cannot train (yet): relabel rounds, select, auxiliary losses."""
    if cfg.relabel is not None:
        raise NotImplementedError("training.relabel: the ensemble has no relabelling rounds; train with train_pairs")
    if cfg.select is not None:
        raise NotImplementedError(
            "training.select: the ensemble keeps epochs by validation loss; train with train_pairs"
        )
    if cfg.sequence is not None or any(m.recurrent for m in models):
        raise ValueError("the pair ensemble trains stateless networks; recurrent ones train through time")
    if len(models) != len(seeds) or not models:
        raise ValueError(f"{len(models)} models for {len(seeds)} seeds")
    if any(auxiliary_targets(m, dataset, cfg, s) is not None for m, s in zip(models, seeds)):
        raise NotImplementedError(
            "auxiliary losses: the ensemble trains the movement loss alone; train with train_pairs"
        )


def param_groups(models: Sequence[Network], cfg: TrainingConfig, kernel: Kernel) -> tuple[torch.Tensor, list[float]]:
    """Each element's group in a flat row (P,) and the groups' learning rates, read off
    the optimizer :func:`~callosum.framework.learn.loop.make_optimizer` builds (so the
    groups are the serial run's, ``training.layer_lr`` checked as there)."""
    optimizer = make_optimizer(models[0], cfg)
    name_of = {id(p): name for name, p in models[0].named_parameters()}
    marks = torch.full((1, kernel.n_params), -1.0)
    views = kernel.views(marks)
    for number, group in enumerate(optimizer.param_groups):
        for p in group["params"]:
            views[name_of[id(p)]].fill_(float(number))
    if (marks < 0).any():
        raise AssertionError("an ensemble weight belongs to no optimizer group")
    return marks[0].long(), [float(g["lr"]) for g in optimizer.param_groups]


class Validation:
    """Each seed's validation loss (``weighting.mean_loss``) of stacked weights, over
    chunks of every seed's validation rows at once (a seed's short chunks padded)."""

    def __init__(self, rows: EnsembleRows, device: torch.device) -> None:
        longest = max(len(v) for v in rows.val)
        self.n_rows = [len(v) for v in rows.val]
        self.index = torch.zeros((len(rows.val), longest), dtype=torch.long)
        self.weight = torch.zeros((len(rows.val), longest))
        for s, v in enumerate(rows.val):
            self.index[s, : len(v)] = rows.x_index(s, v)
            self.weight[s, : len(v)] = rows.w[rows.w_index(s, v).to(rows.w.device)].cpu()
        self.index, self.weight, self.rows = self.index.to(device), self.weight.to(device), rows

    def __call__(self, kernel: Kernel, weights: torch.Tensor) -> list[float]:
        n_seeds, total = len(self.n_rows), torch.zeros(len(self.n_rows), dtype=torch.float64, device=weights.device)
        n_in = self.rows.n_inputs
        n_out = self.rows.xy.shape[1] - n_in
        for lo in range(0, self.index.shape[1], VALIDATION_CHUNK):
            idx = self.index[:, lo : lo + VALIDATION_CHUNK]
            xy = self.rows.xy.index_select(0, idx.reshape(-1)).view(n_seeds, idx.shape[1], -1)
            x, y = xy[..., :n_in], xy[..., n_in:]
            w = self.weight[:, lo : lo + VALIDATION_CHUNK]
            count = torch.tensor([min(max(n - lo, 0), idx.shape[1]) for n in self.n_rows], device=w.device)
            sums = (w[..., None] * (kernel.forward(weights, x) - y) ** 2).sum((1, 2))
            total += (sums / (count * n_out).clamp(min=1)).double() * count
        return [t / max(1, n) for t, n in zip(total.tolist(), self.n_rows)]


@dataclass
class EpochPlan:
    """One epoch's minibatches of every live seed, in its own order: global rows
    ``index`` and loss weights ``weight`` (S, steps · batch; 0 past a seed's rows), and
    per step each seed's row count (steps, S) and loss scale 1 / (rows · outputs)."""

    index: torch.Tensor
    weight: torch.Tensor
    count: torch.Tensor
    scale: torch.Tensor
    n_batches: dict[int, int]
    n_rows: dict[int, int]


def draw_epoch(
    rows: EnsembleRows, live: list[int], generators: list[torch.Generator], batch: int, device: torch.device
) -> EpochPlan:
    """Each live seed's shuffle, drawn from its generator as ``train_pairs`` draws it."""
    n_seeds, n_out = len(rows.train), rows.xy.shape[1] - rows.n_inputs
    orders = {s: rows.train[s][torch.randperm(len(rows.train[s]), generator=generators[s])] for s in live}
    n_batches = {s: math.ceil(len(o) / batch) for s, o in orders.items()}
    steps = max(n_batches.values())
    index = torch.zeros((n_seeds, steps * batch), dtype=torch.int32 if len(rows.xy) < 2**31 else torch.long)
    weight = torch.zeros((n_seeds, steps * batch), device=device)
    count = torch.zeros((steps, n_seeds))
    for s, order in orders.items():
        index[s, : len(order)] = rows.x_index(s, order)
        weight[s, : len(order)] = rows.w[rows.w_index(s, order).to(device)]
        count[:, s] = (len(order) - torch.arange(steps) * batch).clamp(0, batch).float()
    count = count.to(device)
    scale = torch.where(count > 0, 1.0 / (count * n_out).clamp(min=1), 0.0)  # float32, as mean's 1 / numel
    return EpochPlan(index.to(device), weight, count, scale, n_batches, {s: len(o) for s, o in orders.items()})


def train_epoch(
    net: Kernel,
    rows: EnsembleRows,
    plan: EpochPlan,
    flat: torch.Tensor,
    optimizer: StackedOptimizer,
    average: StackedAverage | None,
) -> list[float]:
    """One epoch's minibatch steps of every seed in ``plan``; each one's mean training loss."""
    n_seeds, batch, width = flat.shape[0], plan.weight.shape[1] // plan.count.shape[0], rows.xy.shape[1]
    running = torch.zeros(n_seeds, dtype=torch.float64, device=flat.device)
    chunk = rows.xy
    for k in range(plan.count.shape[0]):
        if k % GATHER_STEPS == 0:  # the next minibatches' rows in one gather (faster than one each)
            at = plan.index[:, k * batch : (k + GATHER_STEPS) * batch]
            chunk = rows.xy.index_select(0, at.reshape(-1)).view(n_seeds, at.shape[1], width)
        xy = chunk[:, (k % GATHER_STEPS) * batch : (k % GATHER_STEPS + 1) * batch]
        loss, grad = net.loss_and_grad(
            flat,
            xy[..., : rows.n_inputs],
            xy[..., rows.n_inputs :],
            plan.weight[:, k * batch : (k + 1) * batch],
            plan.scale[k],
        )
        stepping = [s for s, n in plan.n_batches.items() if k < n]
        mask = None if len(stepping) == n_seeds else stepping
        optimizer.step(flat, grad, mask)
        if average is not None:
            average.update(flat, mask)
        running += loss.double() * plan.count[k].double()  # train_pairs: Σ loss.item() · len(idx)
    total = running.tolist()
    return [total[s] / max(1, plan.n_rows.get(s, 0)) for s in range(n_seeds)]


def train_pairs_ensemble(
    models: Sequence[Network],
    dataset: TeacherDataset,
    cfg: TrainingConfig,
    seeds: list[int],
    checkpoint: Path | None = None,
    on_epoch: Callable[[int, int, float], bool] | None = None,
    kernel: str = "auto",
    device: str | torch.device = "cpu",
) -> list[TrainResult]:
    """Train ``models[i]`` with seed ``seeds[i]`` (each as ``train_pairs(models[i], dataset,
    cfg, _, seeds[i])`` would, without relabelling) all at once; each model ends holding
    its kept weights. ``checkpoint``: the ensemble's checkpoint, written after every epoch
    and removed at the end; training resumes from it (same config, seeds and kernel).
    ``on_epoch(i, epoch, seconds)`` may stop seed i (returning True). ``kernel``: "auto",
    "bmm" or "vmap" (:func:`.ensemble_kernels.make_kernel`); ``device``: where the
    stacked weights and the rows live (CPU by default; the draws stay on the CPU)."""
    check_ensemble(models, dataset, cfg, seeds)
    device = torch.device(device)
    for m in models:
        m.train()  # as fit does before each epoch (a network may prepare itself here)
    rows, generators = ensemble_rows(dataset, cfg, float(models[0].output_scale), seeds)
    net = make_kernel(models, kernel).to(device)
    group, lrs = param_groups(models, cfg, net)
    flat = pack(net, models).to(device)
    optimizer = StackedOptimizer(cfg.optimizer, len(models), group.to(device), lrs, cfg.momentum)
    average = None if cfg.average is None else StackedAverage(flat, cfg.average)
    validate = Validation(rows.to(device), device)
    best = torch.zeros_like(flat)
    states: list[dict[str, Any]] = [
        {"epoch": 0, "best": math.inf, "bad": 0, "kept": False, "history": [], "seconds": 0.0, "active": True}
        for _ in seeds
    ]
    config = {"training": cfg.model_dump(mode="json"), "seeds": list(seeds), "kernel": net.name}
    saved, source = latest_checkpoint(checkpoint) if checkpoint is not None else (None, None)
    if saved is not None and saved.get("config") == config:
        flat, best, states = saved["flat"].to(device), saved["best"].to(device), saved["states"]
        optimizer.load_state_dict(saved["optimizer"])
        if average is not None:
            average.load_state_dict(saved["average"])
        for g, state in zip(generators, saved["generators"]):
            g.set_state(state)
        console.print(f"resuming the ensemble at epoch {max(s['epoch'] for s in states)} from {source}", markup=False)
    with progress_bar(cfg.epochs, f"training {len(models)} seeds") as bar:
        bar(max(s["epoch"] for s in states))
        while any(s["active"] for s in states):
            t0 = time.perf_counter()
            live = [s for s, state in enumerate(states) if state["active"]]
            plan = draw_epoch(rows, live, generators, cfg.batch_size, device)
            train = train_epoch(net, rows, plan, flat, optimizer, average)
            optimizer.decay(cfg.lr_decay)  # ExponentialLR.step after every epoch
            kept = flat if average is None else average.weights  # the average is validated and kept
            val = validate(net, kept)
            share = (time.perf_counter() - t0) / len(live)
            for s in live:
                state = states[s]
                state["seconds"] += share
                state["history"].append((train[s], val[s]))
                state["epoch"] += 1
                if val[s] < state["best"] - 1e-12:
                    state.update(best=val[s], bad=0, kept=True)
                    best[s] = kept[s]
                else:
                    state["bad"] += 1
                stop = on_epoch is not None and on_epoch(s, state["epoch"], state["seconds"])
                state["active"] = not stop and state["epoch"] < cfg.epochs and state["bad"] < cfg.patience
            if checkpoint is not None:
                payload = {"config": config, "flat": flat.cpu(), "best": best.cpu(), "states": states}
                payload["optimizer"] = {
                    k: v.cpu() if torch.is_tensor(v) else v for k, v in optimizer.state_dict().items()
                }
                payload["generators"] = [g.get_state() for g in generators]
                if average is not None:
                    payload["average"] = {"weights": average.weights.cpu(), "counts": average.counts}
                save_checkpoint(checkpoint, payload, keep_previous=True)
            bar(1)
            bar.note(f"{len(live)} seeds  val {min(val[s] for s in live):.3g}..{max(val[s] for s in live):.3g}")
    return finish(models, net, best, states, rows, checkpoint)


def finish(
    models: Sequence[Network],
    net: Kernel,
    best: torch.Tensor,
    states: list[dict[str, Any]],
    rows: EnsembleRows,
    checkpoint: Path | None,
) -> list[TrainResult]:
    """Load each seed's kept weights into its network; each seed's result."""
    results = []
    views = net.views(best.cpu())
    for s, (model, state) in enumerate(zip(models, states)):
        if not state["kept"]:
            raise RuntimeError(f"seed {s} of the ensemble never had a finite validation loss: no weights to keep")
        weights = model.state_dict()
        weights.update({name: views[name][s].clone() for name in trainable_names(model)})
        model.load_state_dict(weights)
        model.eval()
        samples = len(rows.train[s])
        results.append(
            TrainResult(
                [t for t, _ in state["history"]],
                [v for _, v in state["history"]],
                state["seconds"],
                state["epoch"],
                samples,
                state["epoch"] * samples,
                best=state["best"],
            )
        )
    if checkpoint is not None:
        discard_checkpoint(checkpoint)
    return results

"""A pair ensemble's rows (issue 31): every seed's (input, scaled teacher output, loss
weight) rows in shared tensors, the teacher set's rows stored once (:class:`EnsembleRows`,
:func:`ensemble_rows`), each seed's epoch of minibatches drawn from its own generator
(:func:`draw_epoch`), and each seed's validation loss of stacked weights
(:class:`Validation`); :mod:`.ensemble` trains on them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterator, Sequence

import numpy as np
import torch

from callosum.framework.configs import TrainingConfig
from callosum.framework.contracts import as_problems
from callosum.framework.learn.datasets import TeacherDataset
from callosum.framework.learn.pairs import ENCODE_CHUNK, goal_samples, split_by_trajectory
from callosum.framework.learn.weighting import loss_weights, subset_weights

if TYPE_CHECKING:
    from callosum.framework.learn.ensemble_kernels import Kernel

VALIDATION_CHUNK = 65536  # rows per seed per validation forward, as weighting.mean_loss


@dataclass
class EnsembleRows:
    """Every seed's pairs in shared tensors: ``xy`` holds each row's input and scaled
    teacher output side by side (one gather per minibatch), first the teacher set's rows
    0 … n−1 (the same for every seed), then each seed's own rows (goal samples), seed after
    seed, then each relabelling round's new rows, seed after seed. ``segments[s]``: where
    seed s's rows lie, as (first row in its own numbering, first row of ``xy``) of each
    run of them, the teacher set's (0, 0) first. ``w[s]``: seed s's loss weights in its own
    numbering (normalised by its own mean, ``weight_mean``). ``train``/``val``: each seed's
    rows in its own numbering (that of its ``dataset_tensors``); ``teacher_ids``: the teacher
    trajectories of its training split (the tasks its relabelling rounds roll out).

    ``xy`` is the used head of ``store``, whose tail is reserved for the rounds' rows: pages
    never written are never resident, so a round's rows are written in place instead of
    copying every row into a larger tensor (a 6-seed Table 1 row holds ~1.4 GB of them)."""

    xy: torch.Tensor
    n_inputs: int
    w: list[torch.Tensor]
    n: int
    segments: list[torch.Tensor]
    train: list[torch.Tensor]
    val: list[torch.Tensor]
    weight_mean: list[float]
    teacher_ids: list[np.ndarray]
    store: torch.Tensor
    drawn: dict[int, tuple[torch.Tensor, torch.Tensor]] = field(default_factory=dict)  # see training_rows

    def training_rows(self, s: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Seed ``s``'s training rows as rows of ``xy`` (int32 while ``xy`` has fewer than
        2³¹ rows) and their loss weights, kept until its rows grow: an epoch's shuffle is
        then two gathers, not a search of the segments and three gathers."""
        got = self.drawn.get(s)
        if got is None:
            train = self.train[s]
            got = self.drawn[s] = (self.x_index(s, train).to(self.index_dtype), self.w[s][train.to(self.w[s].device)])
        return got

    @property
    def index_dtype(self) -> torch.dtype:
        """Rows of ``xy`` as int32 while there are fewer than 2³¹ of them."""
        return torch.int32 if len(self.xy) < 2**31 else torch.long

    def x_index(self, s: int, local: torch.Tensor) -> torch.Tensor:
        """Rows of ``xy`` of seed ``s``'s rows ``local`` (its own numbering)."""
        seg = self.segments[s].to(local.device)
        at = torch.searchsorted(seg[:, 0].contiguous(), local, right=True) - 1
        return local - seg[at, 0] + seg[at, 1]

    def grow(self, extra: Sequence[tuple[torch.Tensor, torch.Tensor] | None]) -> None:
        """Append each seed's new rows (``extra[s]``: rows and weights, or None), numbered on
        from its last row and taken into its training rows (last, as ``train_pairs``
        appends them). Views of the old ``xy`` stay valid (the store moves only when its
        reserve runs out)."""
        used = len(self.xy)
        total = used + sum(0 if more is None else len(more[0]) for more in extra)
        if total > len(self.store):  # the reserve ran out: a larger store (one copy)
            store = torch.empty((total + total // 4, self.xy.shape[1]), device=self.store.device)
            store[:used] = self.xy
            self.store = store
        at = used
        for s, more in enumerate(extra):
            if more is None:
                continue
            local = len(self.w[s])  # the seed's next row number
            self.store[at : at + len(more[0])] = more[0].to(self.store.device)
            self.segments[s] = torch.cat([self.segments[s], torch.tensor([[local, at]])])
            self.w[s] = torch.cat([self.w[s], more[1].to(self.w[s].device)])
            self.train[s] = torch.cat([self.train[s], torch.arange(local, local + len(more[0]))])
            at += len(more[0])
        self.xy = self.store[:total]
        self.drawn.clear()

    def to(self, device: torch.device) -> EnsembleRows:
        if device != self.xy.device:  # no reserve there: a round's rows then grow a new store
            self.store = self.xy.to(device)
            self.xy = self.store
        self.w = [w.to(device) for w in self.w]
        self.drawn.clear()
        return self


def seed_pairs(
    dataset: TeacherDataset, cfg: TrainingConfig, output_scale: float, seeds: list[int]
) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor, float]]:
    """:func:`~callosum.framework.learn.pairs.dataset_tensors` of every seed, the teacher
    set encoded once: yields the teacher rows' ``(x, y)`` first, then each seed's
    goal-sample rows ``(x, y)``, all its weights ``w`` and their mean before normalising
    (``Pairs.weight_mean``), bit for bit dataset_tensors' (tests/test_ensemble.py)."""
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
    yield x, torch.from_numpy(raw / output_scale), torch.empty(0), math.nan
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
        mean = float(tensor.mean())
        yield ex_x, torch.from_numpy(ex_raw / output_scale), tensor / mean, mean


def ensemble_rows(
    dataset: TeacherDataset, cfg: TrainingConfig, output_scale: float, seeds: list[int]
) -> tuple[EnsembleRows, list[torch.Generator]]:
    """The seeds' pairs and splits, and each seed's generator as the split left it."""
    n = len(dataset)
    parts = seed_pairs(dataset, cfg, output_scale, seeds)
    x, y, _, _ = next(parts)
    own = [(torch.cat([ex_x, ex_y], dim=1), w, mean) for ex_x, ex_y, w, mean in parts]
    used = n + sum(len(xy) for xy, _, _ in own)
    store = torch.empty((used + reserve(dataset, cfg, len(seeds)), x.shape[1] + y.shape[1]))
    store[:n, : x.shape[1]], store[:n, x.shape[1] :] = x, y
    segments, train, val, generators = list[torch.Tensor](), [], [], []
    traj = np.asarray(dataset.arrays["trajectory"], dtype=np.int64)
    teacher_ids, at = list[np.ndarray](), n
    for seed, (xy, _, _) in zip(seeds, own):
        store[at : at + len(xy)] = xy
        segments.append(torch.tensor([[0, 0], [n, at]]))
        at += len(xy)
        generator = torch.Generator().manual_seed(seed)
        train_rows, val_rows = split_by_trajectory(dataset, cfg.validation, generator)
        train.append(torch.cat([train_rows, torch.arange(n, n + len(xy))]))  # goal samples: training only
        val.append(val_rows)
        generators.append(generator)
        teacher_ids.append(np.unique(traj[train_rows.numpy()]))
    weights, means = [w for _, w, _ in own], [mean for _, _, mean in own]
    rows = EnsembleRows(
        store[:used], x.shape[1], weights, n, segments, train, val, means, teacher_ids, store
    )  # fmt: skip
    return rows, generators


def reserve(dataset: TeacherDataset, cfg: TrainingConfig, n_seeds: int) -> int:
    """Rows reserved for the relabelling rounds: every round's tasks, each continued
    trajectory taken twice as long as the teacher's mean (a bound that may run out: the
    store then grows)."""
    if cfg.relabel is None:
        return 0
    mean_length = len(dataset) / max(1, len(np.unique(dataset.arrays["trajectory"])))
    return int(cfg.relabel.rounds * cfg.relabel.problems * n_seeds * 2 * mean_length)


class Validation:
    """Each seed's validation loss (``weighting.mean_loss``) of stacked weights, over
    chunks of every seed's validation rows at once (a seed's short chunks padded, each
    seed's loss summed over its own rows)."""

    def __init__(self, rows: EnsembleRows, device: torch.device) -> None:
        # whole chunks: every forward has the same shape however many seeds and rows there
        # are, so a seed's loss is the same bits in any ensemble (a matmul's kernel, and so
        # its rounding, may change with the row count)
        longest = -(-max(len(v) for v in rows.val) // VALIDATION_CHUNK) * VALIDATION_CHUNK
        self.n_rows = [len(v) for v in rows.val]
        self.index = torch.zeros((len(rows.val), longest), dtype=torch.long)
        self.weight = torch.zeros((len(rows.val), longest))
        for s, v in enumerate(rows.val):
            self.index[s, : len(v)] = rows.x_index(s, v)
            self.weight[s, : len(v)] = rows.w[s][v.to(rows.w[s].device)].cpu()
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
            terms = w[..., None] * (kernel.forward(weights, x) - y) ** 2
            # each seed summed over its own rows alone: padding would change the summation
            # order, and with it a seed's loss by its ensemble's other seeds
            sums = torch.stack([terms[s, : int(c)].sum() for s, c in enumerate(count.tolist())])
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
    n_rows = {s: len(rows.train[s]) for s in live}
    n_batches = {s: math.ceil(n / batch) for s, n in n_rows.items()}
    steps = max(n_batches.values())
    index = torch.zeros((n_seeds, steps * batch), dtype=rows.index_dtype)
    weight = torch.zeros((n_seeds, steps * batch), device=device)
    count = torch.zeros((steps, n_seeds))
    for s in live:  # one seed at a time: one shuffle held at once
        order = torch.randperm(n_rows[s], generator=generators[s])
        at, w = rows.training_rows(s)
        # index_select, not at[order]: the same rows, several times faster than advanced
        # indexing's general kernel (bench/bench_relabel_epoch.py times the shuffle both ways)
        torch.index_select(at, 0, order, out=index[s, : n_rows[s]])
        weight[s, : n_rows[s]] = w.index_select(0, order.to(w.device)).to(device)
        count[:, s] = (n_rows[s] - torch.arange(steps) * batch).clamp(0, batch).float()
    count = count.to(device)
    scale = torch.where(count > 0, 1.0 / (count * n_out).clamp(min=1), 0.0)  # float32, as mean's 1 / numel
    return EpochPlan(index.to(device), weight, count, scale, n_batches, n_rows)

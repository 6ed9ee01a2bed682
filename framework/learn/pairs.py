"""Pair assembly: the (input, scaled teacher output, loss weight) rows a stateless
network trains on, goal samples around each trajectory's end, and the validation split
by whole trajectories.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from callosum.framework.configs import TrainingConfig
from callosum.framework.contracts import as_problems
from callosum.framework.learn.datasets import TeacherDataset
from callosum.framework.learn.weighting import loss_weights, subset_weights

ENCODE_CHUNK = 500_000


def goal_samples(dataset: TeacherDataset, cfg: TrainingConfig, seed: int) -> dict[str, np.ndarray]:
    """Teacher samples around each trajectory's final posture g: q = g + N(0, spread²),
    teacher output g − q (the planner's own −∇V there: its furthest visible path point
    is the end itself), kept only where that straight line is exactly collision-free and
    in range. They teach the precise final approach that a few end samples per
    trajectory cannot (networks otherwise stop a degree or two short)."""
    a, body = dataset.arrays, dataset.body
    ids = np.asarray(a["trajectory"])
    last = len(ids) - 1 - np.unique(ids[::-1], return_index=True)[1]
    final = np.repeat(np.asarray(a["posture"], dtype=float)[last], cfg.goal_samples, axis=0)
    traj = np.repeat(ids[last], cfg.goal_samples)
    q = final + np.random.default_rng(seed).normal(0.0, cfg.goal_spread, size=final.shape)
    keep = body.segment_clear(q, final) & body.in_bounds(q)
    g = (final - q)[keep]
    delta = np.where(np.linalg.norm(g, axis=1, keepdims=True) > 1.0, g / np.linalg.norm(g, axis=1, keepdims=True), g)
    return {"posture": q[keep], "trajectory": traj[keep], "gradient": g, "delta": delta}


@dataclass
class Pairs:
    """(input, scaled teacher output, loss weight) rows of a stateless training; rows
    appended later (:meth:`append`) are weighted on the teacher set's scale."""

    x: torch.Tensor
    y: torch.Tensor
    w: torch.Tensor
    output_scale: float
    loss_floor: float
    weight_mean: float

    def append(self, x: np.ndarray, raw: np.ndarray, weight: np.ndarray | None = None) -> torch.Tensor:
        """Add rows (inputs, teacher outputs in output units, and their subset weights,
        if any); returns their indices."""
        start = len(self.x)
        w = loss_weights(raw, self.loss_floor) / self.weight_mean
        w = w if weight is None else w * weight
        self.x = torch.cat([self.x, torch.from_numpy(x.astype(np.float32))])
        self.y = torch.cat([self.y, torch.from_numpy((raw / self.output_scale).astype(np.float32))])
        self.w = torch.cat([self.w, torch.from_numpy(w.astype(np.float32))])
        return torch.arange(start, len(self.x))


def dataset_tensors(dataset: TeacherDataset, cfg: TrainingConfig, output_scale: float, seed: int = 0) -> Pairs:
    """All inputs (encoded in chunks to bound memory), scaled teacher outputs, and the
    per-sample loss weights; goal samples, if asked for, come after the dataset's."""
    n = len(dataset)
    extra = goal_samples(dataset, cfg, seed) if cfg.goal_samples else None
    m = 0 if extra is None else len(extra["posture"])
    x = torch.empty((n + m, dataset.task.n_inputs), dtype=torch.float32)
    for lo in range(0, n, ENCODE_CHUNK):
        hi = min(lo + ENCODE_CHUNK, n)
        x[lo:hi] = torch.from_numpy(dataset.inputs(slice(lo, hi)))
    raw = np.asarray(dataset.arrays[cfg.target], dtype=np.float32)
    if extra is not None:
        problems = {k: v[extra["trajectory"]] for k, v in dataset.problems.items()}
        x[n:] = torch.from_numpy(
            dataset.task.encode(dataset.body, extra["posture"], as_problems(problems)).astype(np.float32)
        )
        raw = np.concatenate([raw, extra[cfg.target].astype(np.float32)])
    y = torch.from_numpy(raw / output_scale)
    weights = loss_weights(raw, cfg.loss_floor)
    if cfg.subset_weights:
        traj = np.asarray(dataset.arrays["trajectory"], dtype=np.int64)
        traj = traj if extra is None else np.concatenate([traj, extra["trajectory"]])
        per_problem = subset_weights(dataset.task, cfg.subset_weights, as_problems(dataset.problems))
        weights = (weights * per_problem[traj]).astype(np.float32)
    w = torch.from_numpy(weights)
    mean = float(w.mean())
    return Pairs(x, y, w / mean, output_scale, cfg.loss_floor, mean)


def validation_trajectories(n_traj: int, fraction: float, generator: torch.Generator) -> torch.Tensor:
    """A random ``fraction`` (at least one) of the trajectories, as a boolean mask."""
    val_traj = torch.randperm(n_traj, generator=generator)[: max(1, math.ceil(fraction * n_traj))]
    is_val = torch.zeros(n_traj, dtype=torch.bool)
    is_val[val_traj] = True
    return is_val


def split_by_trajectory(
    dataset: TeacherDataset, fraction: float, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample indices of training and validation sets; whole trajectories go to one side."""
    is_val = validation_trajectories(dataset.n_trajectories, fraction, generator)
    sample_val = is_val[torch.from_numpy(np.asarray(dataset.arrays["trajectory"], dtype=np.int64))]
    return torch.nonzero(~sample_val).squeeze(1), torch.nonzero(sample_val).squeeze(1)

"""Auxiliary training targets: an optional part of a network trained on pairs.

A network that also provides ``auxiliary_targets(body, postures)`` and
``auxiliary_loss(x, targets)`` (:class:`callosum.framework.capabilities.AuxiliaryNetwork`)
is trained on the weighted MSE of its movements *plus* ``auxiliary_loss`` on the same
minibatch: :func:`auxiliary_targets` asks it, once before training, for a target row
per training sample, computed from the sample's posture and the body (e.g. the
``modular`` architecture's danger readout: a function of the body's clearance). A
network that answers None (or has no such method) is trained exactly as before: the
loop's arithmetic and random draws are untouched.

The rows follow :func:`callosum.framework.learn.pairs.dataset_tensors`: the
dataset's samples, then its goal samples (drawn again from the same seed). The
validation loss, which picks the epoch kept, stays the movement loss alone: a run is
kept for what it is scored on.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from callosum.framework.configs import TrainingConfig
    from callosum.framework.learn.datasets import TeacherDataset
    from callosum.framework.learn.networks import Network


def sample_postures(dataset: TeacherDataset, cfg: TrainingConfig, seed: int) -> np.ndarray:
    """The posture of every row of :func:`~callosum.framework.learn.pairs.dataset_tensors`."""
    from callosum.framework.learn.pairs import goal_samples

    postures = np.asarray(dataset.arrays["posture"], dtype=float)
    if cfg.goal_samples:
        postures = np.concatenate([postures, goal_samples(dataset, cfg, seed)["posture"]])
    return postures


def auxiliary_targets(model: Network, dataset: TeacherDataset, cfg: TrainingConfig, seed: int) -> torch.Tensor | None:
    """The network's auxiliary target rows (n_rows, k), float32, or None when it asks
    for none."""
    ask = getattr(model, "auxiliary_targets", None)
    if ask is None:
        return None
    postures = sample_postures(dataset, cfg, seed)
    targets = ask(dataset.body, postures)
    if targets is None:
        return None
    targets = np.asarray(targets, dtype=np.float32)
    if targets.ndim != 2 or len(targets) != len(postures):
        raise ValueError(f"auxiliary_targets gave shape {targets.shape}; expected ({len(postures)}, k)")
    return torch.from_numpy(targets)


def auxiliary_loss(model: Network, targets: torch.Tensor, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """The network's auxiliary loss on minibatch rows ``idx`` of inputs ``x``; rows past
    the targets (added during training, e.g. by relabelling rounds) have none and are
    left out of it."""
    has = idx < len(targets)
    rows = idx if bool(has.all()) else idx[has]
    if not len(rows):
        return torch.zeros(())
    return model.auxiliary_loss(x[rows], targets[rows])  # type: ignore[operator]

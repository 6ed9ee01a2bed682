"""Per-sample loss weights of a training on pairs or sequences, and the weighted loss.

A teacher output's weight is 1 / max(|output|, ``training.loss_floor``)², so the small
steps near a goal count as much as the long ones far from it; ``training.subset_weights``
multiplies the problems of a task's subsets. Each training divides its samples' weights
by their mean over the teacher set, so the loss keeps its scale.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from collections.abc import Mapping

    from callosum.framework.contracts import Problems, Task
    from callosum.framework.learn.networks import Network


def loss_weights(raw: np.ndarray, floor: float) -> np.ndarray:
    """1 / max(|teacher output|, floor)², unnormalised (see ``TrainingConfig.loss_floor``)."""
    return 1.0 / np.maximum(np.linalg.norm(raw, axis=-1), floor) ** 2


def subset_weights(task: Task, weights: Mapping[str, float] | None, problems: Problems) -> np.ndarray:
    """Per-problem loss weights of ``training.subset_weights``: the product of the
    weights of the task's subsets that hold a problem, 1 where none does. Unnormalised:
    each training divides its samples' weights by their mean over the teacher set, so
    the loss keeps its scale (and the gradient clip its meaning)."""
    out = np.ones(len(problems["start"]))
    subsets = getattr(task, "subsets", {})
    for name, weight in (weights or {}).items():
        out = np.where(np.asarray(subsets[name](problems), dtype=bool), out * weight, out)
    return out


def weighted_mse(out: torch.Tensor, y: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    return (w[:, None] * (out - y) ** 2).mean()


def mean_loss(model: Network, x: torch.Tensor, y: torch.Tensor, w: torch.Tensor, rows: torch.Tensor) -> float:
    total = 0.0
    with torch.no_grad():
        for lo in range(0, len(rows), 65536):
            idx = rows[lo : lo + 65536]
            total += float(weighted_mse(model(x[idx]), y[idx], w[idx])) * len(idx)
    return total / max(1, len(rows))

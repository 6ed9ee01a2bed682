"""The optimizer and the weight average of :mod:`.ensemble`, on the seeds' stacked
weights: one flat row (P,) per seed, updated in place for the seeds that take a step
(``rows``; None: all), each seed with its own step count.

The arithmetic is that of ``torch.optim.Adam`` and ``torch.optim.SGD`` (momentum, no
dampening) on CPU (their single-tensor path), element by element: the same in-place ops
in the same order, the same Python-float bias corrections, step sizes cast to float32
as those optimizers' scalar arguments are. Parameter groups (each block's
``training.layer_lr`` multiplier, the biases at ``training.lr``) are a group number per
element of a row; their learning rates decay once per epoch as
``torch.optim.lr_scheduler.ExponentialLR`` decays them (lr ← lr · gamma). The average
is ``AveragedModel`` with ``get_ema_multi_avg_fn(decay)``: the first step copied, then
a ← lerp(a, w, 1 − decay).
"""

from __future__ import annotations

from typing import Any

import torch


def _select(tensor: torch.Tensor, index: torch.Tensor | None) -> torch.Tensor:
    return tensor if index is None else tensor.index_select(0, index)


def _put(tensor: torch.Tensor, index: torch.Tensor | None, value: torch.Tensor) -> None:
    if index is not None:
        tensor.index_copy_(0, index, value)


class StackedOptimizer:
    """Adam (``kind`` "adam": betas 0.9, 0.999, eps 1e-8) or momentum SGD ("momentum")
    over ``n_seeds`` rows of ``group`` (P,): each element's group, whose learning rate
    is ``lrs[group]``."""

    def __init__(self, kind: str, n_seeds: int, group: torch.Tensor, lrs: list[float], momentum: float = 0.9) -> None:
        self.kind, self.group, self.lrs, self.momentum = kind, group, list(lrs), momentum
        self.betas, self.eps = (0.9, 0.999), 1e-8
        self.steps = [0] * n_seeds
        shape = (n_seeds, len(group))
        self.first = torch.zeros(shape, device=group.device)  # Adam's exp_avg; SGD's momentum buffer
        self.second = torch.zeros(shape, device=group.device)  # Adam's exp_avg_sq

    def decay(self, gamma: float) -> None:
        """The epoch's lr decay (ExponentialLR.step)."""
        self.lrs = [lr * gamma for lr in self.lrs]

    def step(self, flat: torch.Tensor, grad: torch.Tensor, rows: list[int] | None) -> None:
        """One step of the seeds ``rows`` (None: all), in place on ``flat`` (S, P)."""
        seeds = list(range(len(self.steps))) if rows is None else rows
        index = None if rows is None else torch.tensor(rows, device=flat.device)
        for s in seeds:
            self.steps[s] += 1
        p, g, m = _select(flat, index), _select(grad, index), _select(self.first, index)
        if self.kind == "adam":
            v = _select(self.second, index)
            self._adam(p, g, m, v, [self.steps[s] for s in seeds])
            _put(self.second, index, v)
        else:
            self._sgd(p, g, m)
        _put(flat, index, p)
        _put(self.first, index, m)

    def _adam(self, p: torch.Tensor, g: torch.Tensor, m: torch.Tensor, v: torch.Tensor, steps: list[int]) -> None:
        beta1, beta2 = self.betas
        m.lerp_(g, 1 - beta1)
        v.mul_(beta2).addcmul_(g, g, value=1 - beta2)
        corrections1 = [1 - beta1**step for step in steps]
        step_size = torch.tensor([[-(lr / c) for lr in self.lrs] for c in corrections1], dtype=torch.float64)
        root2 = torch.tensor([(1 - beta2**step) ** 0.5 for step in steps], dtype=torch.float64)
        step_size = step_size.to(device=p.device, dtype=p.dtype)[:, self.group]
        root2 = root2.to(device=p.device, dtype=p.dtype)[:, None]
        denom = (v.sqrt() / root2).add_(self.eps)
        p.add_((step_size * m) / denom)  # addcdiv_(m, denom, value=-step_size): p + value · m / denom

    def _sgd(self, p: torch.Tensor, g: torch.Tensor, m: torch.Tensor) -> None:
        m.mul_(self.momentum).add_(g)  # a seed's first step: 0 · momentum + g, its buffer is g itself (exactly)
        lr = torch.tensor([-lr for lr in self.lrs], dtype=torch.float64).to(device=p.device, dtype=p.dtype)
        p.add_(m * lr[self.group])  # add_(buf, alpha=-lr)

    def state_dict(self) -> dict[str, Any]:
        return {"steps": self.steps, "lrs": self.lrs, "first": self.first, "second": self.second}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.steps, self.lrs = list(state["steps"]), list(state["lrs"])
        self.first, self.second = state["first"].to(self.group.device), state["second"].to(self.group.device)


class StackedAverage:
    """Each seed's exponential moving average of its weights, updated after its steps."""

    def __init__(self, flat: torch.Tensor, decay: float) -> None:
        self.decay = decay
        self.weights = torch.zeros_like(flat)
        self.counts = [0] * flat.shape[0]

    def update(self, flat: torch.Tensor, rows: list[int] | None) -> None:
        seeds = list(range(len(self.counts))) if rows is None else rows
        index = None if rows is None else torch.tensor(rows, device=flat.device)
        a, w = _select(self.weights, index), _select(flat, index)
        fresh = [i for i, s in enumerate(seeds) if self.counts[s] == 0]
        if len(fresh) == len(seeds):
            a.copy_(w)
        else:
            a.lerp_(w, 1 - self.decay)
            if fresh:
                at = torch.tensor(fresh, device=flat.device)
                a.index_copy_(0, at, w.index_select(0, at))
        _put(self.weights, index, a)
        for s in seeds:
            self.counts[s] += 1

    def state_dict(self) -> dict[str, Any]:
        return {"weights": self.weights, "counts": self.counts}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.weights, self.counts = state["weights"].to(self.weights.device), list(state["counts"])

"""How the ``lesion`` probe cuts: which weights, and what the cut pathway then carries.

A target is a block (``"left->right"``), several blocks cut together
(``"left->right+right->left"``: one lesion order over all their weights, so fraction f
cuts f of the whole) or a unit set. Three readings of "cut" (``cut``):

- ``zero``: the cut weights are zeroed; the pathway carries nothing (the dissertation's
  lesion, and ``evaluation.lesion``).
- ``rest``: the pathway carries, in place of its source units' activity, their activity
  at rest — the mean over the probe's problems of the units' response at the start
  posture with the target withheld, after the settle steps.
- ``mean``: the pathway carries their mean activity over every step of the intact
  network's trials on the probe's problems.

A clamped weight w from unit j to unit i adds w · c_j to unit i's net input, whatever
unit j does: it is zeroed and w · c_j moves into unit i's bias (exact, since a block is
linear into its receiving layer). Clamping needs a hidden source layer: a block out of
the input has no resting activity of its own here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import numpy as np
import torch

if TYPE_CHECKING:
    from callosum.api import Network, ProbeContext, Problems

Cut = Literal["zero", "rest", "mean"]


def blocks_of(target: str) -> list[str]:
    """The blocks a block target names (``a->b+c->d`` → both)."""
    return target.split("+")


def layer_values(ctx: ProbeContext, problems: Problems, cut: Cut) -> dict[str, torch.Tensor]:
    """Per hidden layer, the activity a clamped pathway carries (``rest`` or ``mean``)."""
    if cut == "rest":
        rec = ctx.collect(ctx.task.withheld(problems), keep=False, steps=1, scored=False)
        values = rec.activity[:, rec.onset].mean(0)
    else:
        rec = ctx.collect(problems, keep=False, scored=False)
        values = np.nanmean(rec.activity.reshape(-1, rec.activity.shape[-1]), axis=0)
    out = {}
    for layer in dict.fromkeys(rec.units.layer.tolist()):
        cols = np.flatnonzero(rec.units.layer == layer)
        out[layer] = torch.as_tensor(values[cols][np.argsort(rec.units.index[cols])], dtype=torch.float32)
    return out


@torch.no_grad()
def cut_weights(model: Network, block: str, flat: torch.Tensor, values: dict[str, torch.Tensor] | None) -> None:
    """Cut the weights of ``block`` at flat indices ``flat``: zeroed, their share of the
    clamped source activity (``values``; None: ``zero``) moved into the receiver's bias."""
    source, target = block.split("->")
    weight = model.block(source, target).weight
    mask = torch.zeros(weight.numel(), dtype=torch.bool)
    mask[flat] = True
    mask = mask.view_as(weight)
    if values is not None:
        model.biases[target] += (weight * mask) @ values[source]
    weight[mask] = 0.0


def cut_target(
    model: Network, target: str, fraction: float, order: torch.Tensor, values: dict[str, torch.Tensor] | None
) -> None:
    """Cut the first ``round(fraction · N)`` of ``order`` (a permutation of the target's
    N weights, its blocks' flattened weights in turn)."""
    blocks = blocks_of(target)
    sizes = [model.block(*b.split("->")).weight.numel() for b in blocks]
    chosen = order[: round(fraction * sum(sizes))]
    start = 0
    for block, size in zip(blocks, sizes):
        mine = chosen[(chosen >= start) & (chosen < start + size)] - start
        cut_weights(model, block, mine, values)
        start += size


@torch.no_grad()
def silence_units(model: Network, units: list[tuple[str, int]], values: dict[str, torch.Tensor] | None) -> None:
    """Cut every weight that carries these units' activity out of their layer."""
    for name in model.blocks:
        source, target = name.split("->")
        cols = [i for layer, i in units if layer == source]
        if cols:
            rows, width = model.block(source, target).weight.shape
            flat = torch.arange(rows)[:, None] * width + torch.tensor(cols)[None, :]
            cut_weights(model, name, flat.reshape(-1), values)


def folded(moved: np.ndarray) -> np.ndarray:
    """Per trial, did the arms fold (every joint's total Δq negative: each component of
    the movement vector negative, §4.6's "the arms fold into one another")?"""
    return np.asarray((moved < 0).all(axis=1))

"""Control networks for probes: what a probe measures without the run's training.

A probe config's ``null`` (:class:`callosum.framework.components.ProbeConfig`) swaps the
trained network for one of two controls, probed by the very same protocol:

- ``untrained``: the run's own network at its initial weights
  (:func:`~callosum.framework.learn.trained.build_network`: the seed the training started
  from), with the run's ``evaluation.lesion`` blocks cut as in the trained one. Runs of
  several seeds give several untrained nets.
- ``shuffled``: the trained network with each block's weights permuted at random within
  the block (a block's weight distribution kept, its wiring destroyed); biases and the
  output scale are kept, so each layer keeps its operating point. A lesioned block is
  all zeros and stays so.

A property that the untrained net shows as strongly as the trained one was not made by
training (a logistic unit fed by random weights is tuned to something); one that the
shuffled net keeps comes from the weights' distribution, not from their arrangement.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Task
    from callosum.framework.learn.networks import Network
    from callosum.framework.study import RunSpec

_SHUFFLE = 0x5_4FF1E  # random-stream tag of the shuffled null (see callosum.framework.seeds)


def null_network(kind: str, spec: RunSpec, body: Body, task: Task, trained: Network) -> Network:
    """The ``kind`` control of run ``spec`` whose trained network is ``trained``."""
    from callosum.framework.learn.trained import build_network

    if kind == "untrained":
        model = build_network(spec, body, task)
        for block in spec.evaluation.lesion or ():
            model.lesion(block)
        return model
    if kind == "shuffled":
        return shuffled(trained, int(np.random.default_rng([spec.seed, _SHUFFLE]).integers(2**31)))
    raise ValueError(f"unknown null {kind!r}: 'untrained' or 'shuffled'")


@torch.no_grad()
def shuffled(model: Network, seed: int) -> Network:
    """A copy of ``model`` with every block's weights permuted within the block (blocks
    in name order, one generator)."""
    import copy

    out = copy.deepcopy(model)
    generator = torch.Generator().manual_seed(seed)
    for name in sorted(out.blocks):
        weight = out.block(*name.split("->")).weight
        flat = weight.reshape(-1)
        weight.copy_(flat[torch.randperm(flat.numel(), generator=generator)].reshape(weight.shape))
    return out

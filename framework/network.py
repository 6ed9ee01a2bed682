"""The network contract: the one class every architecture plugin's network subclasses.

A network is a set of named connection blocks (``"input->h1"``, ``"h1->out"``,
``"left->right"`` …), each a bias-free linear map, plus one bias per receiving layer.
Naming blocks is what lets probes read, lesion or detach exactly one pathway. Networks
run step by step (``step``), carrying a state that is ``None`` for feedforward ones, and
report every hidden layer's activation at each step.

It sits with the contracts, below everything that drives, trains or probes a network;
:mod:`callosum.framework.learn.networks` re-exports it beside the weight files.
"""

from __future__ import annotations

from typing import Any, cast

import torch
from torch import nn

Hidden = dict[str, torch.Tensor]


class Network(nn.Module):
    """The one network class: every architecture's network subclasses it, and this
    docstring is the network contract (:mod:`callosum.api` exports it).

    ``Network(sizes, blocks, output_scale)`` builds what the framework and the probes
    use on every network; a subclass writes :meth:`step` (and, for a network trained
    through time, :meth:`initial_state` and ``run``):

    - ``blocks``: an ``nn.ModuleDict`` of bias-free ``nn.Linear`` named
      ``"source->target"``, one per pair in ``blocks`` (``sizes[source]`` →
      ``sizes[target]`` units). What the ``lesion`` probe and ``evaluation.lesion``
      name, read and zero, and what :class:`callosum.framework.probes.record.Units`
      lists per unit as its outgoing blocks.
    - ``biases``: one bias per receiving layer; ``sizes``: layer → units (the
      ``lesion`` probe's unit sets name units ``"layer:index"`` against it).
    - ``output_scale``: a buffer; :meth:`degrees` turns outputs into degrees.
    - :meth:`forward` ``(x) → out``: one step from the initial state (pair training's
      ``net(x)``), written here from :meth:`step`.
    - :meth:`step` ``(x, state) → (out, new state, layers)``: ``layers`` maps each
      hidden layer's name to its activity (B, units). Its keys, widths and order name
      the units every probe reports (``layer:index``, side: the body's effector a layer is
      named after, else ``all``) and are the activity a probe records.
    - :meth:`lesion`, :meth:`n_parameters`, ``state_dict``/``load_state_dict`` (from
      ``nn.Module``: weight files and checkpoints are state dicts).
    - ``recurrent``: False here; True for a network trained through time, which then
      has capability ``run``.

    Optional capabilities (:data:`callosum.framework.capabilities.CAPABILITIES`; what
    needs one that a network lacks says which member is missing, through
    :func:`callosum.framework.capabilities.missing_capability`):

    - ``run(x, h)`` (:class:`~callosum.framework.capabilities.RecurrentNetwork`): a whole
      sequence at once; required of a builder with ``recurrent = True``.
    - ``matrices()`` (:class:`~callosum.framework.capabilities.LogisticRecurrentNetwork`):
      the step as one logistic recurrence (w_in, w_rec, w_comm, b_hidden, w_out,
      b_out); required by the ``fixed-points`` probe.
    - ``auxiliary_targets(body, postures)`` and ``auxiliary_loss(x, targets)``
      (:class:`~callosum.framework.capabilities.AuxiliaryNetwork`): an auxiliary loss
      beside the movement in pair training.

    :func:`callosum.framework.testing.check_component` checks the members and every
    capability a network has.
    """

    recurrent = False
    output_scale: torch.Tensor  # a buffer, registered in __init__

    def __init__(self, sizes: dict[str, int], blocks: list[tuple[str, str]], output_scale: float) -> None:
        super().__init__()
        self.sizes = dict(sizes)
        self.blocks = nn.ModuleDict({f"{a}->{b}": nn.Linear(sizes[a], sizes[b], bias=False) for a, b in blocks})
        receivers = dict.fromkeys(b for _, b in blocks)
        self.biases = nn.ParameterDict({layer: nn.Parameter(torch.zeros(sizes[layer])) for layer in receivers})
        self.register_buffer("output_scale", torch.tensor(float(output_scale)))

    def block(self, source: str, target: str) -> nn.Linear:
        """The block ``"source->target"``."""
        return cast(nn.Linear, self.blocks[f"{source}->{target}"])  # ModuleDict items are typed Module

    def into(self, target: str, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Net input of layer ``target``: its bias plus every block arriving from ``inputs``."""
        total = self.biases[target]
        for name, linear in self.blocks.items():
            source, dest = name.split("->")
            if dest == target and source in inputs:
                total = total + linear(inputs[source])
        return total

    def initial_state(self, batch: int) -> Any:
        """The state before the first step of ``batch`` trials (None: feedforward)."""
        return None

    def step(self, x: torch.Tensor, state: Any) -> tuple[torch.Tensor, Any, Hidden]:
        """One step: inputs (B, n_inputs) → the output (B, n_outputs) in output units, the
        new state, and every hidden layer's activity {layer: (B, units)}."""
        raise NotImplementedError

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The output (B, n_outputs) of one step from the initial state: what pair training
        calls (``net(x)``) on a stateless network. A subclass may write a faster one."""
        return self.step(x, self.initial_state(len(x)))[0]

    def degrees(self, out: torch.Tensor) -> torch.Tensor:
        """Output units → joint-angle degrees (targets were divided by ``output_scale``)."""
        return out * self.output_scale

    @torch.no_grad()
    def lesion(
        self,
        block: str,
        fraction: float = 1.0,
        generator: torch.Generator | None = None,
        order: torch.Tensor | None = None,
    ) -> int:
        """Zero ``fraction`` of block ``block``'s weights (chosen at random); returns how many.

        The weights cut are the first ``round(fraction · numel)`` of ``order``, a
        permutation of the block's flattened weight indices: by default a fresh
        ``torch.randperm`` (from ``generator``); given one, lesions of growing fractions
        with the same order are nested (each contains the smaller ones)."""
        if block not in self.blocks:
            raise KeyError(f"no block {block!r}; blocks: {', '.join(self.blocks)}")
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"lesion fraction must be in [0, 1] (got {fraction})")
        weight = cast(nn.Linear, self.blocks[block]).weight
        k = round(fraction * weight.numel())
        if order is None:
            order = torch.randperm(weight.numel(), generator=generator)
        elif order.shape != (weight.numel(),):
            raise ValueError(f"lesion order of block {block!r} must permute its {weight.numel()} weights")
        weight.view(-1)[order[:k]] = 0.0
        return k

    def n_parameters(self) -> int:
        """How many weights and biases the network has."""
        return sum(p.numel() for p in self.parameters())

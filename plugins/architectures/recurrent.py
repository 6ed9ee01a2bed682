"""Architectures ``recurrent``, ``partially-segregated`` and ``fully-segregated`` (§4.2–4.3).

One class, :class:`RecurrentNet`, wires logistic hidden layers from named blocks; the
three architectures are three wirings of it (Fig. 13–19):

- ``recurrent``: ``input->hidden``, ``hidden->hidden``, ``hidden->out`` (no input→out).
- ``partially-segregated``: layers ``left`` and ``right`` both fed by ``input``, each
  recurrent within itself (``left->left``, ``right->right``), joined by the commissure
  (``left->right``, ``right->left``), each driving only its own arm's outputs
  (``left->out_left``: θ1, θ2; ``right->out_right``: θ3, θ4).
- ``fully-segregated``: as partially, but each layer sees only its own side's input
  units (``input_left->left``, ``input_right->right``; the split is ``task.input_sides``).

With ``detach_commissure`` the commissure carries activity forward but no error backward
(the dissertation's training variant): the crossing activity is detached from the graph,
while the commissure weights themselves still learn from the receiving side's error.

For speed the blocks are assembled once per call into one input matrix, one recurrent
matrix (plus a commissure matrix when detached) and one output matrix, so each time
step costs one or two small matrix products whatever the wiring.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, TYPE_CHECKING, cast

import torch
from pydantic import Field

from callosum.api import Component, ComponentConfig, Hidden, Matrices, Network, hookimpl

if TYPE_CHECKING:
    from callosum.api import Task

INITIAL_ACTIVITY = 0.5  # Fig. 30: units start near 0.5, the logistic's midpoint


class RecurrentConfig(ComponentConfig):
    hidden: int = Field(32, ge=1, description="logistic units in the fully recurrent layer")


class SegregatedConfig(ComponentConfig):
    hidden: int = Field(16, ge=1, description="logistic units in each of the left and right layers")
    detach_commissure: bool = Field(False, description="commissure passes activity forward but no error back")


SIDES = ("left", "right")  # the segregated layers, one per arm
LATERAL = tuple((a, b) for a in SIDES for b in SIDES)  # recurrent within each, the commissure across


def two_sides(task: Task) -> None:
    """The segregated nets are the dissertation's two hemispheres, one per arm: they need
    a body whose effectors are ``left`` and ``right`` (each arm's joints one half of the
    posture), as the task's ``input_sides`` name them."""
    if set(task.input_sides) != set(SIDES):
        raise ValueError(
            f"a segregated network needs a body with a 'left' and a 'right' arm; this run's effectors are "
            f"{', '.join(map(repr, task.input_sides)) or 'none'}"
        )


def _halves(n: int) -> dict[str, tuple[int, ...]]:
    """Output units per side: the body's joints are (left θ1, θ2, right θ3, θ4)."""
    return {"left": tuple(range(n // 2)), "right": tuple(range(n // 2, n))}


class LogisticRecurrence(torch.autograd.Function):
    """h_t = σ(drive_t + W_rec h_{t−1} + W_comm h_{t−1}) over all steps, with a hand-written
    backward pass through time: the loop does one product per step each way and the
    weight gradients are one product over all steps, ~10x faster than autograd's
    per-step graph. Each step writes into preallocated rows (no per-step tensors), bit
    for bit the plain per-step formula. ``w_comm`` (or None) is the detached commissure:
    its activity goes forward, its error does not go back into the sending layer."""

    @staticmethod
    def forward(
        ctx: Any, drive: torch.Tensor, h0: torch.Tensor, w_rec: torch.Tensor, w_comm: torch.Tensor | None
    ) -> torch.Tensor:
        w_t = (w_rec if w_comm is None else w_rec + w_comm).T
        hs = torch.empty_like(drive)
        h = h0
        for t in range(drive.shape[0]):  # written in place: no per-step allocation or copy
            h = torch.sigmoid_(torch.addmm(drive[t], h, w_t, out=hs[t]))
        ctx.save_for_backward(h0, hs, w_rec)
        ctx.has_comm = w_comm is not None
        return hs

    @staticmethod
    def backward(ctx: Any, grad_hs: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        h0, hs, w_rec = ctx.saved_tensors
        grad_pre = torch.empty_like(hs)
        complement = 1.0 - hs  # σ' = h (1 − h); (g · h) · (1 − h) in that order, as per step
        carry = torch.zeros_like(h0)  # dL/dh_t arriving from step t+1
        for t in range(hs.shape[0] - 1, -1, -1):
            step = torch.add(grad_hs[t], carry, out=grad_pre[t]).mul_(hs[t]).mul_(complement[t])
            carry = step @ w_rec
        previous = torch.cat([h0[None], hs[:-1]]).reshape(-1, hs.shape[-1])
        grad_w = grad_pre.reshape(-1, hs.shape[-1]).T @ previous
        return grad_pre, carry, grad_w, grad_w if ctx.has_comm else None


def wiring(
    inputs: Mapping[str, object], lateral: Sequence[tuple[str, str]], outputs: Mapping[str, object]
) -> list[tuple[str, str]]:
    """A :class:`RecurrentNet`'s blocks in order, from its layers alone (no sizes): each
    layer's input block (``input->layer`` when ``inputs[layer]`` is None, i.e. it sees every
    input unit, else ``input_<layer>->layer``), the ``lateral`` blocks, then each output
    layer's block (``layer->out`` for a single one, else ``layer->out_<layer>``)."""
    return [
        *(("input" if units is None else f"input_{layer}", layer) for layer, units in inputs.items()),
        *lateral,
        *((layer, "out" if len(outputs) == 1 else f"out_{layer}") for layer in outputs),
    ]


class RecurrentNet(Network):
    """Logistic hidden layers run in a fixed order; every block a bias-free linear map.

    ``hidden``: layer → units. ``inputs``: hidden layer → the input units it sees
    (``None`` = all, through ``input->layer``; a tuple = only those, through
    ``input_<side>->layer``). ``lateral``: recurrent blocks (source, target), applied to
    the previous step's activity. ``outputs``: hidden layer → the output units it drives.
    """

    recurrent = True

    def __init__(
        self,
        n_inputs: int,
        n_outputs: int,
        hidden: dict[str, int],
        inputs: dict[str, tuple[int, ...] | None],
        lateral: Sequence[tuple[str, str]],
        outputs: dict[str, tuple[int, ...]],
        commissure: tuple[str, ...],
        detach_commissure: bool,
        output_scale: float,
    ) -> None:
        sizes = {"input": n_inputs, **hidden}
        blocks = wiring(inputs, lateral, outputs)
        self.input_units: dict[str, tuple[int, ...]] = {}
        for (source, _), units in zip(blocks, inputs.values()):
            if units is not None:
                sizes[source] = len(units)
            self.input_units[source] = tuple(range(n_inputs)) if units is None else tuple(units)
        self.output_units: dict[str, tuple[int, ...]] = {}
        for (_, target), units in zip(blocks[len(blocks) - len(outputs) :], outputs.values()):
            sizes[target] = len(units)
            self.output_units[target] = tuple(units)
        super().__init__(sizes, blocks, output_scale)
        self.hidden_layers = tuple(hidden)
        self.n_inputs, self.n_outputs = n_inputs, n_outputs
        self.commissure = tuple(commissure)
        self.detach_commissure = detach_commissure
        offsets, total = {}, 0
        for layer in self.hidden_layers:
            offsets[layer], total = slice(total, total + hidden[layer]), total + hidden[layer]
        self.offsets, self.n_hidden = offsets, total

    # -- assembly ----------------------------------------------------------------------
    def matrices(self) -> Matrices:
        """Capability ``matrices``: the blocks as whole-network matrices (differentiable;
        lesions show through); a detached commissure's blocks are ``w_comm``, else it is
        None and they are in ``w_rec``."""
        w = cast(torch.nn.Linear, self.blocks[next(iter(self.blocks))]).weight  # ModuleDict items are typed Module
        zeros = lambda *shape: torch.zeros(*shape, dtype=w.dtype)  # noqa: E731
        w_in, w_rec, w_out = (
            zeros(self.n_hidden, self.n_inputs),
            zeros(self.n_hidden, self.n_hidden),
            zeros(self.n_outputs, self.n_hidden),
        )
        w_comm = zeros(self.n_hidden, self.n_hidden) if self.detach_commissure and self.commissure else None
        b_out = zeros(self.n_outputs)
        for name, block in self.blocks.items():
            linear = cast(torch.nn.Linear, block)  # ModuleDict items are typed Module
            source, target = name.split("->")
            if source in self.input_units:
                w_in[self.offsets[target], list(self.input_units[source])] = linear.weight
            elif target in self.output_units:
                w_out[list(self.output_units[target]), self.offsets[source]] = linear.weight
            else:
                into = w_comm if (w_comm is not None and name in self.commissure) else w_rec
                into[self.offsets[target], self.offsets[source]] = linear.weight
        for target, units in self.output_units.items():
            b_out[list(units)] = self.biases[target]
        b_hidden = torch.cat([self.biases[layer] for layer in self.hidden_layers])
        return {"w_in": w_in, "w_rec": w_rec, "w_comm": w_comm, "w_out": w_out, "b_hidden": b_hidden, "b_out": b_out}

    # -- running -----------------------------------------------------------------------
    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.full((batch, self.n_hidden), INITIAL_ACTIVITY)

    def split(self, h: torch.Tensor) -> Hidden:
        """Whole-network activity (..., units) → {layer: activity}."""
        return {layer: h[..., self.offsets[layer]] for layer in self.hidden_layers}

    def run(self, x: torch.Tensor, h: torch.Tensor, m: Matrices | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Inputs (T, B, n_inputs) from state ``h`` (B, units) → outputs (T, B, n_outputs)
        and hidden activity (T, B, units). The input projection and the outputs are one
        product each over all steps; only the recurrence loops."""
        m = m or self.matrices()
        drive = torch.addmm(m["b_hidden"], x.reshape(-1, x.shape[-1]), m["w_in"].T).view(*x.shape[:2], -1)
        hs = LogisticRecurrence.apply(drive, h, m["w_rec"], m["w_comm"])
        out = torch.addmm(m["b_out"], hs.reshape(-1, self.n_hidden), m["w_out"].T).view(*x.shape[:2], -1)
        return out, hs

    def step(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, Hidden]:
        out, hs = self.run(x[None], state)
        return out[0], hs[0], self.split(hs[0])


class RecurrentBuilder:
    recurrent = True  # trained through time on sequences (``training.sequence``)

    def __init__(self, config: RecurrentConfig) -> None:
        self.config = config

    def build(self, n_inputs: int, n_outputs: int, task: Task, output_scale: float) -> RecurrentNet:
        return RecurrentNet(
            n_inputs,
            n_outputs,
            {"hidden": self.config.hidden},
            {"hidden": None},
            [("hidden", "hidden")],
            {"hidden": tuple(range(n_outputs))},
            (),
            False,
            output_scale,
        )

    def block_names(self) -> list[str]:
        return [f"{a}->{b}" for a, b in wiring({"hidden": None}, [("hidden", "hidden")], {"hidden": ()})]


class SegregatedBuilder:
    """Left and right layers; ``full`` also splits the inputs by ``task.input_sides``."""

    recurrent = True

    def __init__(self, config: SegregatedConfig, full: bool) -> None:
        self.config, self.full = config, full

    def build(self, n_inputs: int, n_outputs: int, task: Task, output_scale: float) -> RecurrentNet:
        two_sides(task)
        if self.full:
            inputs: dict[str, tuple[int, ...] | None] = {side: tuple(task.input_sides[side]) for side in SIDES}
        else:
            inputs = dict.fromkeys(SIDES)
        return RecurrentNet(
            n_inputs,
            n_outputs,
            dict.fromkeys(SIDES, self.config.hidden),
            inputs,
            LATERAL,
            _halves(n_outputs),
            ("left->right", "right->left"),
            self.config.detach_commissure,
            output_scale,
        )

    def block_names(self) -> list[str]:
        own: tuple[int, ...] | None = () if self.full else None  # only the names matter: own inputs, or all
        return [f"{a}->{b}" for a, b in wiring(dict.fromkeys(SIDES, own), LATERAL, dict.fromkeys(SIDES))]


@hookimpl
def callosum_architectures() -> list[Component]:
    return [
        Component(
            name="recurrent",
            factory=RecurrentBuilder,
            config=RecurrentConfig,
            summary="One fully recurrent layer of 32 logistic units; no input→output path (Fig. 13).",
        ),
        Component(
            name="partially-segregated",
            factory=lambda config: SegregatedBuilder(config, full=False),
            config=SegregatedConfig,
            summary="Left/right recurrent layers of 16 seeing all inputs, joined by a commissure (Fig. 15).",
        ),
        Component(
            name="fully-segregated",
            factory=lambda config: SegregatedBuilder(config, full=True),
            config=SegregatedConfig,
            summary="Left/right recurrent layers of 16, each seeing only its own side's inputs (Fig. 16).",
        ),
    ]

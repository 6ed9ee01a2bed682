"""Architecture ``feedforward`` (Fig. 6): two logistic hidden layers, every layer wired to
every later one, linear outputs."""

from __future__ import annotations

from typing import Any, TYPE_CHECKING

import torch
from pydantic import Field

from callosum.api import Component, ComponentConfig, Hidden, Network, hookimpl

if TYPE_CHECKING:
    from callosum.api import Task


class FeedForwardConfig(ComponentConfig):
    hidden: tuple[int, int] = Field((16, 16), description="units in hidden layers h1 and h2")


LAYERS = ("input", "h1", "h2", "out")
BLOCKS = [(a, b) for i, a in enumerate(LAYERS) for b in LAYERS[i + 1 :]]  # every layer to every later one


class FeedForward(Network):
    """Blocks input→h1, input→h2, input→out, h1→h2, h1→out, h2→out (Fig. 6).

    The direct input→out block lets the net compute ``goal − q`` linearly; the hidden
    layers add the collision-avoiding correction (§3.3).
    """

    def __init__(self, n_inputs: int, n_outputs: int, hidden: tuple[int, int], output_scale: float) -> None:
        sizes = dict(zip(LAYERS, (n_inputs, *hidden, n_outputs), strict=True))
        super().__init__(sizes, BLOCKS, output_scale)

    def step(self, x: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any, Hidden]:
        h1 = torch.sigmoid(self.into("h1", {"input": x}))
        h2 = torch.sigmoid(self.into("h2", {"input": x, "h1": h1}))
        out = self.into("out", {"input": x, "h1": h1, "h2": h2})
        return out, None, {"h1": h1, "h2": h2}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.step(x)[0]


class FeedForwardBuilder:
    def __init__(self, config: FeedForwardConfig) -> None:
        self.config = config

    def build(self, n_inputs: int, n_outputs: int, task: Task, output_scale: float) -> FeedForward:
        return FeedForward(n_inputs, n_outputs, self.config.hidden, output_scale)

    def block_names(self) -> list[str]:
        return [f"{a}->{b}" for a, b in BLOCKS]


@hookimpl
def callosum_architectures() -> list[Component]:
    return [
        Component(
            name="feedforward",
            factory=FeedForwardBuilder,
            config=FeedForwardConfig,
            summary="Two logistic hidden layers of 16, each layer wired to all later ones (Fig. 6).",
        )
    ]

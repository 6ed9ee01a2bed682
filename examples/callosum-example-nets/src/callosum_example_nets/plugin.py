"""Architecture ``one-hidden-mlp``: inputs → one logistic hidden layer → linear outputs.

Subclassing :class:`callosum.api.Network` gives the named blocks, the per-layer biases,
output scaling and lesions; the subclass only wires its layers in ``step``. Everything
the plugin imports from callosum comes from :mod:`callosum.api`.
"""

from __future__ import annotations

from typing import Any

import torch
from pydantic import Field

from callosum.api import Component, ComponentConfig, Hidden, Network, Task, hookimpl


class MLPConfig(ComponentConfig):
    hidden: int = Field(32, ge=1, description="logistic units in the hidden layer")


BLOCKS = [("input", "hidden"), ("hidden", "out")]


class OneHiddenMLP(Network):
    """Blocks ``input->hidden`` and ``hidden->out``; feedforward, so the state is None."""

    def __init__(self, n_inputs: int, n_outputs: int, hidden: int, output_scale: float) -> None:
        sizes = {"input": n_inputs, "hidden": hidden, "out": n_outputs}
        super().__init__(sizes, BLOCKS, output_scale)

    def step(self, x: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any, Hidden]:
        hidden = torch.sigmoid(self.into("hidden", {"input": x}))
        return self.into("out", {"hidden": hidden}), None, {"hidden": hidden}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.step(x)[0]


class MLPBuilder:
    """What the factory returns: ``build`` is called once per run with the task's sizes."""

    def __init__(self, config: MLPConfig) -> None:
        self.config = config

    def build(self, n_inputs: int, n_outputs: int, task: Task, output_scale: float) -> OneHiddenMLP:
        return OneHiddenMLP(n_inputs, n_outputs, self.config.hidden, output_scale)

    def block_names(self) -> list[str]:
        """Optional: the blocks ``build`` wires, so validating a study's ``evaluation.lesion``
        needs no network (the contract checker compares them with a built one)."""
        return [f"{a}->{b}" for a, b in BLOCKS]


@hookimpl
def callosum_architectures() -> list[Component]:
    return [
        Component(
            name="one-hidden-mlp",
            factory=MLPBuilder,
            config=MLPConfig,
            summary="One logistic hidden layer (32 units) between inputs and outputs; no direct path.",
        )
    ]

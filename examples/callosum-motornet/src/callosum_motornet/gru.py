"""Architecture ``motornet-gru``: MotorNet's ``PolicyGRU`` shape as a callosum network.

One GRU layer (``h1``) and a sigmoid linear readout, initialised as MotorNet initialises
its policy (Xavier-uniform input and readout weights, orthogonal recurrent weights, zero
GRU biases, readout bias −5), written from named bias-free blocks so that callosum's
probes can read and lesion each pathway: ``input->h1`` and ``h1->h1`` carry the three
gates (reset, update, candidate: 3·H rows, in ``torch.nn.GRU``'s order) and
``h1->out`` is the readout. Its outputs are in (0, 1): muscle excitations.
"""

from __future__ import annotations

from typing import Any

import torch
from pydantic import Field
from torch import nn

from callosum.api import ComponentConfig, Hidden, Network, Task


class GRUConfig(ComponentConfig):
    hidden: int = Field(256, ge=1, description="GRU units (MotorNet's examples use 256)")


class MotorNetGRU(Network):
    """h' = GRU(x, h); out = σ(W_out h' + b_out)."""

    recurrent = True

    def __init__(self, n_inputs: int, n_outputs: int, hidden: int, output_scale: float) -> None:
        super().__init__({"input": n_inputs, "h1": hidden, "out": n_outputs}, [("h1", "out")], output_scale)
        self.hidden = hidden
        self.blocks["input->h1"] = nn.Linear(n_inputs, 3 * hidden, bias=False)
        self.blocks["h1->h1"] = nn.Linear(hidden, 3 * hidden, bias=False)
        self.biases["h1"] = nn.Parameter(torch.zeros(3 * hidden))  # b_ih; MotorNet's b_hh is zero too
        self.b_hn = nn.Parameter(torch.zeros(hidden))  # the candidate's recurrent bias, inside r ⊙ (·)
        with torch.no_grad():
            nn.init.xavier_uniform_(self.blocks["input->h1"].weight)
            nn.init.orthogonal_(self.blocks["h1->h1"].weight)
            nn.init.xavier_uniform_(self.blocks["h1->out"].weight)
            self.biases["out"].fill_(-5.0)

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(batch, self.hidden)

    def step(self, x: torch.Tensor, state: Any) -> tuple[torch.Tensor, torch.Tensor, Hidden]:
        h = self.initial_state(len(x)) if state is None else state
        gi = torch.addmm(self.biases["h1"], x, self.blocks["input->h1"].weight.T)
        gh = h @ self.blocks["h1->h1"].weight.T
        i_r, i_z, i_n = gi.chunk(3, dim=1)
        h_r, h_z, h_n = gh.chunk(3, dim=1)
        r = torch.sigmoid(i_r + h_r)
        z = torch.sigmoid(i_z + h_z)
        n = torch.tanh(i_n + r * (h_n + self.b_hn))
        h = n + z * (h - n)
        out = torch.sigmoid(torch.addmm(self.biases["out"], h, self.blocks["h1->out"].weight.T))
        return out, h, {"h1": h}

    def run(self, x: torch.Tensor, h: Any = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Inputs (T, B, n_inputs) from state ``h`` → outputs (T, B, n_outputs) and hidden
        activity (T, B, H)."""
        outs, hs = [], []
        for t in range(len(x)):
            out, h, _ = self.step(x[t], h)
            outs.append(out)
            hs.append(h)
        return torch.stack(outs), torch.stack(hs)


class GRUBuilder:
    recurrent = True

    def __init__(self, config: GRUConfig) -> None:
        self.config = config

    def build(self, n_inputs: int, n_outputs: int, task: Task, output_scale: float) -> MotorNetGRU:
        return MotorNetGRU(n_inputs, n_outputs, self.config.hidden, output_scale)

    def block_names(self) -> list[str]:
        return ["h1->out", "input->h1", "h1->h1"]

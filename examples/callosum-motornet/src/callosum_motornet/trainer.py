"""Trainer ``motornet-backprop``: a study's network learns from the body's gradient.

What a study selects with ``trainer = { name = "motornet-backprop", ... }`` in place of
imitating a planner (callosum's default): ``batches`` updates of
:func:`callosum_motornet.backprop.train_step`, each on ``batch_size`` movements of
``steps`` network steps, the reaching loss (every hand's distance from its target plus
``activation_weight`` × the mean squared muscle activation, summed over the movement)
backpropagated through MotorNet's integration; Adam at ``lr``, the gradient norm clipped
at ``clip``. ``straight_through``: the gradient reaches an excitation the muscle clips,
for a network whose readout is not squashed
(:func:`~callosum_motornet.backprop.movement_loss`). The movements are MotorNet's
random-target reaches (``problems = "random"``: start postures and targets uniform over
the joint limits, hands cued as the run's task cues them) or the run's own task's
(``"task"``). Every draw comes from the run's training seed. Its metrics: ``train_loss``
(the mean loss of each ``curve_every`` batches, step k = the k-th window),
``train_batches`` and ``train_movements``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field

from callosum.api import ComponentConfig, Network, TrainingMetric
from callosum_motornet.arms import MuscleArms
from callosum_motornet.backprop import train_step
from callosum_motornet.reach import MotorNetReach, RandomReach, ReachConfig


class BackpropConfig(ComponentConfig):
    batches: int = Field(2000, ge=1, description="gradient updates")
    batch_size: int = Field(32, ge=1, description="movements per update (MotorNet's examples: 32)")
    steps: int = Field(100, ge=1, description="network steps per movement (100 × 10 ms: MotorNet's 1 s)")
    lr: float = Field(1e-3, gt=0, description="Adam's learning rate")
    activation_weight: float = Field(1e-2, ge=0, description="weight of the mean squared muscle activation")
    clip: float = Field(1.0, gt=0, description="gradient-norm clip per update")
    straight_through: bool = Field(
        False,
        description="pass the loss's gradient through the muscles' excitation clip (for nets without a squashed "
        "readout); False: MotorNet's loss exactly",
    )
    problems: Literal["random", "task"] = Field(
        "random", description="train on MotorNet's random-target reaches ('random') or on the run's task ('task')"
    )
    curve_every: int = Field(50, ge=1, description="batches per point of the train_loss curve")


class BackpropTrainer:
    """Backpropagation through the muscle body over whole movements."""

    def __init__(self, config: BackpropConfig) -> None:
        self.config = config

    def unfit(self, shape: Any) -> str | None:
        if not isinstance(shape.body, MuscleArms):
            return "it backpropagates through a MotorNet body (motornet-arm26, motornet-bimanual-arm26)"
        if not isinstance(shape.task, MotorNetReach):
            return "its loss reads a MotorNet reaching task's targets (motornet-reach, motornet-centre-out)"
        return None

    def train(self, network: Network, body: Any, task: Any, seed: int) -> Sequence[TrainingMetric]:
        c = self.config
        torch.manual_seed(seed)
        rng = np.random.default_rng(seed)
        sampler = task if c.problems == "task" else RandomReach(ReachConfig(cued=task.config.cued), body)
        optimizer = torch.optim.Adam(network.parameters(), lr=c.lr)
        losses, metrics = [], []
        for _ in range(c.batches):
            problems = sampler.sample(body, c.batch_size, rng)
            losses.append(
                train_step(
                    network, optimizer, body, task, problems, c.steps, c.activation_weight, c.clip, c.straight_through
                )
            )
            if len(losses) % c.curve_every == 0:
                metrics.append(
                    ("train_loss", len(losses) // c.curve_every - 1, float(np.mean(losses[-c.curve_every :])))
                )
        network.eval()
        if len(losses) % c.curve_every:
            metrics.append(("train_loss", len(metrics), float(np.mean(losses[-(len(losses) % c.curve_every) :]))))
        return [
            *metrics,
            ("train_batches", 0, float(c.batches)),
            ("train_movements", 0, float(c.batches * c.batch_size)),
        ]

"""Learning from the body's gradient: MotorNet's way of training a reaching controller.

The network drives the differentiable body over the whole movement and the reaching
loss, summed over time, is backpropagated through the body's own integration: per step,
the distance of every hand from its target (an uncued hand's target is where it
started) plus ``activation_weight`` times the mean squared muscle activation.
:func:`train_step` is one such update (Adam, gradient norm clipped at 1, as MotorNet's
examples train); :func:`movement_loss` the loss alone. The trainer a study selects,
``motornet-backprop``, is :mod:`callosum_motornet.trainer`.
"""

from __future__ import annotations

import numpy as np
import torch

from callosum.api import Network, Problems, problem_arrays
from callosum_motornet.arms import MuscleArms
from callosum_motornet.reach import MotorNetReach


def movement_loss(
    net: Network,
    body: MuscleArms,
    task: MotorNetReach,
    problems: Problems,
    steps: int,
    activation_weight: float = 1e-2,
    straight_through: bool = False,
) -> torch.Tensor:
    """The reaching loss of one movement of ``steps`` network steps, mean over problems.

    ``straight_through``: the loss's gradient reaches an excitation that the muscle clips
    (below its minimum activation, above 1) as if it were not clipped; the movement is
    the same. MotorNet's own loss (False) gives such an output no gradient, so a
    network whose readout is not squashed (callosum's logistic nets have a linear one)
    can silence a muscle for good as soon as its outputs fall below the clip."""
    arrays = problem_arrays(problems)
    state = body.initial_state(np.asarray(arrays["start"], dtype=float))
    targets = torch.as_tensor(arrays["targets"], dtype=torch.float32)
    h = net.initial_state(len(targets))
    total = torch.zeros(())
    for _ in range(steps):
        out, h, _ = net.step(task.observe(body, state, targets), h)
        if straight_through:
            out = out + (out.clamp(body.min_excitation, 1.0) - out).detach()
        state = body.step_tensor(state, out)
        distance = torch.linalg.vector_norm(body.hand_tensor(state) - targets, dim=-1).sum(dim=-1)
        activation = state["muscle"][:, 0, :].square().mean() * body.k
        total = total + distance.mean() + activation_weight * activation
    return total


def train_step(
    net: Network,
    optimizer: torch.optim.Optimizer,
    body: MuscleArms,
    task: MotorNetReach,
    problems: Problems,
    steps: int,
    activation_weight: float = 1e-2,
    clip: float = 1.0,
    straight_through: bool = False,
) -> float:
    """One gradient step on the movement loss (gradient norm clipped at ``clip``); returns the loss."""
    net.train()
    loss = movement_loss(net, body, task, problems, steps, activation_weight, straight_through)
    optimizer.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), max_norm=clip)
    optimizer.step()
    return float(loss.detach())

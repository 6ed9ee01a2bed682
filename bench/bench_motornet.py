"""One training step on MotorNet's arm26, through MotorNet's own loop and through callosum's.

Why: callosum drives MotorNet's muscle arm as a body (``examples/callosum-motornet``); a
controller trained by backpropagation through the body should cost about what MotorNet's
own loop costs (target: callosum's time ≤ 1.2 × MotorNet's).

What is timed, per loop, is one whole training step: draw a batch of 128 random-target
reaches, run a 256-unit GRU policy for 100 steps of the arm (MotorNet's
``RandomTargetReach`` environment and ``PolicyGRU``; callosum's ``motornet-reach`` task,
``motornet-arm26`` body and ``motornet-gru`` network), sum the same reaching loss over
time (hand-to-target distance plus 0.01 × mean squared muscle activation), backpropagate
through the body and take an Adam step with the gradient norm clipped at 1. Both loops
use the same seed, run ``--warmup`` untimed steps, then alternate one timed step each
for ``--repeats`` rounds (so that load on a shared machine falls on both alike); the
medians are compared. Needs ``pip install ./examples/callosum-motornet``.

    python bench/bench_motornet.py            # last line: callosum / MotorNet: 0.93×
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Callable

import numpy as np
import torch

BATCH, HIDDEN, STEPS, WEIGHT = 128, 256, 100, 1e-2


def motornet_loop(seed: int) -> Callable[[], float]:
    import motornet as mn

    torch.manual_seed(seed)
    effector = mn.effector.RigidTendonArm26(muscle=mn.muscle.RigidTendonHillMuscle())
    env = mn.environment.RandomTargetReach(effector=effector, max_ep_duration=STEPS * effector.dt)
    env.reset(seed=seed)
    policy = mn.policy.PolicyGRU(env.observation_space.shape[0], HIDDEN, env.n_muscles, device="cpu")
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)

    def step() -> float:
        h = policy.init_hidden(batch_size=BATCH)
        obs, info = env.reset(options={"batch_size": BATCH})
        loss = torch.zeros(())
        for _ in range(STEPS):
            action, h = policy(obs, h)
            obs, _, _, _, info = env.step(action=action)
            distance = torch.linalg.vector_norm(info["states"]["fingertip"] - info["goal"], dim=-1)
            loss = loss + distance.mean() + WEIGHT * info["states"]["muscle"][:, 0, :].square().mean()
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), max_norm=1.0)
        optimizer.step()
        return float(loss.detach())

    return step


def callosum_loop(seed: int) -> Callable[[], float]:
    from callosum_motornet.arm26 import Arm26, Arm26Config
    from callosum_motornet.backprop import train_step
    from callosum_motornet.gru import GRUBuilder, GRUConfig
    from callosum_motornet.reach import RandomReach, ReachConfig

    torch.manual_seed(seed)
    body = Arm26(Arm26Config())
    task = RandomReach(ReachConfig(), body)
    net = GRUBuilder(GRUConfig(hidden=HIDDEN)).build(task.n_inputs, body.n_controls, task, 1.0)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    rng = np.random.default_rng(seed)

    def step() -> float:
        problems = task.sample(body, BATCH, rng)
        return train_step(net, optimizer, body, task, problems, STEPS, WEIGHT)

    return step


def timed(fn: Callable[[], float]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads, for both loops")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    loops = {"MotorNet": motornet_loop(args.seed), "callosum": callosum_loop(args.seed)}
    for fn in loops.values():
        for _ in range(args.warmup):
            fn()
    seconds: dict[str, list[float]] = {name: [] for name in loops}
    for _ in range(args.repeats):
        for name, fn in loops.items():
            seconds[name].append(timed(fn))
    print(f"one training step: batch {BATCH}, GRU {HIDDEN} units, {STEPS} steps of arm26, {args.threads} thread(s)")
    for name, values in seconds.items():
        print(
            f"  {name:9s} median {statistics.median(values):.3f} s  (min {min(values):.3f}, max {max(values):.3f}, n={len(values)})"
        )
    ratio = statistics.median(seconds["callosum"]) / statistics.median(seconds["MotorNet"])
    print(f"callosum / MotorNet: {ratio:.2f}×")


if __name__ == "__main__":
    main()

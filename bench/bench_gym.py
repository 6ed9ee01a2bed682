"""The gymnasium environments: steps per second of the vectorised environment at 64
sub-environments against the single one, in the same run.

Why: issue 34 requirement 7 — ``BodyTaskVectorEnv`` steps N problems as one numpy batch
(the same dynamics and scoring as ``BodyTaskEnv``, one row of the same batch code), target
≥ 10,000 environment steps per second at 64 environments on 2 cores. Both are driven by
seeded uniform random actions in [-1, 1] (one move of up to η per joint), episodes
restarting as they end (the vector env's next-step autoreset; the single env reset by
hand), after an untimed warm-up (numba compiles, first samples). One summary line per
body and task, e.g.
``two-arm-planar posture-to-posture: 64 envs 41,000 steps/s vs 1 env 3,900 steps/s: 10.5x; target >= 10,000: PASS``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import _common  # noqa: F401  (puts the repository on sys.path)
from callosum.framework.drive.gym_env import BodyTaskEnv, BodyTaskVectorEnv

TARGET = 10_000.0  # steps/s at 64 environments


def single_rate(body: str, task: str, seconds: float, seed: int) -> float:
    """Steps/s of one ``BodyTaskEnv`` over about ``seconds``."""
    env = BodyTaskEnv(body, task)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    for _ in range(50):  # warm-up
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(100):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()
        steps += 100
    return steps / (time.perf_counter() - t0)


def vector_rate(body: str, task: str, n: int, seconds: float, seed: int) -> tuple[float, int]:
    """(steps/s summed over the ``n`` sub-environments, episodes ended) over about ``seconds``."""
    envs = BodyTaskVectorEnv(n, body, task)
    rng = np.random.default_rng(seed)
    envs.reset(seed=seed)
    for _ in range(20):  # warm-up
        envs.step(rng.uniform(-1, 1, (n, envs.body.n_joints)).astype(np.float32))
    batches, ended, t0 = 0, 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(20):
            _, _, terminated, truncated, _ = envs.step(rng.uniform(-1, 1, (n, envs.body.n_joints)).astype(np.float32))
            ended += int((terminated | truncated).sum())
        batches += 20
    return batches * n / (time.perf_counter() - t0), ended


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, default=64, help="sub-environments of the vector env")
    parser.add_argument("--seconds", type=float, default=3.0, help="timed seconds per measurement")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--cases",
        nargs="*",
        default=[
            "two-arm-planar:posture-to-posture",
            "one-arm-planar:posture-to-posture",
            "two-arm-planar:visual-target",
        ],
        help="BODY:TASK pairs",
    )
    args = parser.parse_args()
    worst = float("inf")
    for case in args.cases:
        body, task = case.split(":")
        one = single_rate(body, task, args.seconds, args.seed)
        many, ended = vector_rate(body, task, args.envs, args.seconds, args.seed)
        worst = min(worst, many)
        verdict = "PASS" if many >= TARGET else "FAIL"
        print(
            f"{body} {task}: {args.envs} envs {many:,.0f} steps/s ({ended} episodes ended) vs 1 env {one:,.0f} steps/s: "
            f"{many / one:.1f}x; target >= {TARGET:,.0f}: {verdict}",
            flush=True,
        )
    print(
        f"slowest at {args.envs} envs: {worst:,.0f} steps/s; target >= {TARGET:,.0f}: {'PASS' if worst >= TARGET else 'FAIL'}"
    )


if __name__ == "__main__":
    main()

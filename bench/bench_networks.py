"""Feedforward networks: training cost to Table 1's 97.5 % and rollout throughput.

Why: DESIGN §9's cost row (network 20 ms and 20 KB against the planner's 220 ms) and
issue targets — one p2p network trained to ≥ 97.5 % reached in ≤ 10 min on this CPU,
and 100,000 evaluation trajectories rolled out and scored in ≤ 30 s. The planner is the
baseline, timed on a sample of the same tasks in the same run.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from tempfile import TemporaryDirectory

import torch

from _common import timed
from callosum.framework.configs import RolloutConfig, TrainingConfig
from callosum.framework.learn.datasets import teacher_dataset
from callosum.framework.learn.networks import save_weights
from callosum.framework.plugins import registry
from callosum.framework.drive.rollout import evaluate
from callosum.framework.seeds import evaluation_rng
from callosum.framework.learn.training import train_pairs

TRAIN_TARGET_S, ROLLOUT_TARGET_S, REACHED = 600.0, 30.0, 0.975


def main(n_eval: int, n_check: int, max_epochs: int, n_planner: int) -> None:
    reg = registry()
    body = reg.get("body", "two-arm-planar").build()
    task = reg.get("task", "posture-to-posture").build()
    planner = reg.get("planner", "nf1").build()
    cfg = TrainingConfig(epochs=max_epochs, patience=max_epochs)
    roll = RolloutConfig()
    dataset, data_s = timed(lambda: teacher_dataset(body, task, planner, cfg.trajectories, cfg.dataset_seed))
    print(f"teacher set: {len(dataset):,} samples ({data_s:.1f} s, cached after the first run)", flush=True)
    torch.manual_seed(0)
    model = reg.get("architecture", "feedforward").build().build(task.n_inputs, 4, task, 80.0)
    check = task.sample(body, n_check, evaluation_rng(10**6))
    reached_at: list[tuple[int, float, float]] = []

    def on_epoch(epoch: int, seconds: float) -> bool:
        rate = evaluate(model, body, task, check, roll).scores.rates()["reached"]
        print(
            f"  epoch {epoch}: {seconds:.0f} s of training, {100 * rate:.2f} % reached on {n_check:,} tasks", flush=True
        )
        if rate >= REACHED:
            reached_at.append((epoch, seconds, rate))
        return bool(reached_at)

    with TemporaryDirectory() as tmp:
        result = train_pairs(model, dataset, cfg, Path(tmp) / "ck.pt", 0, on_epoch)
        size = save_weights(Path(tmp) / "w.pt", model, {}).stat().st_size
    rate = dict((m[0], m[2]) for m in result.metrics)["samples_per_s"]
    if reached_at:
        epoch, seconds, got = reached_at[0]
        print(
            f"training to >= {100 * REACHED:.1f} % reached: {seconds:.0f} s ({epoch} epochs, {got:.2%}; "
            f"{rate:,.0f} samples/s); target <= {TRAIN_TARGET_S:.0f} s: {'PASS' if seconds <= TRAIN_TARGET_S else 'FAIL'}"
        )
    else:
        print(f"training: {REACHED:.1%} reached not met in {max_epochs} epochs ({rate:,.0f} samples/s): FAIL")
    print(f"saved network: {size / 1024:.1f} KB, {model.n_parameters()} parameters (dissertation: ~20 KB)")

    problems = task.sample(body, n_eval, evaluation_rng(0))
    ev, net_s = timed(lambda: evaluate(model, body, task, problems, roll))
    sub = {k: v[:n_planner] for k, v in problems.items()}
    planner.plan(body, task, {k: v[:8] for k, v in sub.items()})  # load the map
    _, plan_s = timed(lambda: planner.plan(body, task, sub))
    per_net, per_plan = 1000 * net_s / n_eval, 1000 * plan_s / n_planner
    print(
        f"rollout + scoring of {n_eval:,} p2p tasks: {net_s:.1f} s ({per_net:.3f} ms/task) vs nf1 planner "
        f"{per_plan:.2f} ms/task on {n_planner:,} of them: {per_plan / per_net:.0f}x faster; "
        f"target <= {ROLLOUT_TARGET_S:.0f} s: {'PASS' if net_s <= ROLLOUT_TARGET_S else 'FAIL'} "
        f"(reached {ev.scores.rates()['reached']:.2%})"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n-eval", type=int, default=100_000)
    ap.add_argument("--n-check", type=int, default=5_000, help="tasks scored after each epoch")
    ap.add_argument("--max-epochs", type=int, default=40)
    ap.add_argument("--n-planner", type=int, default=2_000)
    args = ap.parse_args()
    main(args.n_eval, args.n_check, args.max_epochs, args.n_planner)

"""Feedforward networks: training cost to Table 1's 97.5 % and rollout throughput.

Why: DESIGN §9's cost row (network 20 ms and 20 KB against the planner's 220 ms) and
issue targets — one p2p network trained to ≥ 97.5 % reached in ≤ 10 min on this CPU,
and 100,000 evaluation trajectories rolled out and scored in ≤ 30 s. The planner is the
baseline, timed on a sample of the same tasks in the same run. The recipe is a study
run's training config (default: Table 1's p2p run), seed 0; reached is checked after
every epoch on tune-stream tasks, and the time to the target counts everything since
training began (teacher set excluded; relabelling rounds' rollouts and plans included).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from tempfile import TemporaryDirectory


from _common import timed
from callosum.framework.learn.datasets import teacher_dataset
from callosum.framework.learn.trained import build_network
from callosum.framework.learn.networks import save_weights
from callosum.framework.plugins import registry
from callosum.framework.drive.rollout import evaluate
from callosum.framework.seeds import evaluation_rng
from callosum.framework.study import load_study
from callosum.framework.learn.training import train_pairs

TRAIN_TARGET_S, ROLLOUT_TARGET_S, REACHED = 600.0, 30.0, 0.975


def main(n_eval: int, n_check: int, study: Path, label: str, n_planner: int) -> None:
    reg = registry()
    spec = next(r for r in load_study(study, reg).runs if r.label == label and r.seed == 0)
    assert spec.training is not None and spec.rollout is not None
    body, task, planner = spec.component("body"), spec.component("task"), spec.component("planner")
    cfg, roll = spec.training, spec.rollout
    dataset, data_s = timed(lambda: teacher_dataset(body, task, planner, cfg.trajectories, cfg.dataset_seed))
    print(f"teacher set: {len(dataset):,} samples ({data_s:.1f} s, cached after the first run)", flush=True)
    model = build_network(spec, body, task)
    check = task.sample(body, n_check, evaluation_rng(0, "tune"))
    reached_at: list[tuple[int, float, float]] = []
    clock = {"start": time.perf_counter(), "checks": 0.0, "epochs": 0}

    def on_epoch(_: int, __: float) -> bool:  # every epoch of every phase; the check's own time is not counted
        t0 = time.perf_counter()
        clock["epochs"] += 1
        seconds = t0 - clock["start"] - clock["checks"]
        rate = evaluate(model, body, task, check, roll).scores.rates()["reached"]
        clock["checks"] += time.perf_counter() - t0
        print(f"  epoch {clock['epochs']}: {seconds:.0f} s, {100 * rate:.2f} % reached on {n_check:,} tune tasks")
        if rate >= REACHED and not reached_at:
            reached_at.append((int(clock["epochs"]), seconds, rate))
        return False

    with TemporaryDirectory() as tmp:
        result = train_pairs(model, dataset, cfg, Path(tmp) / "ck.pt", 0, on_epoch, planner=planner, rollout=roll)
        size = save_weights(Path(tmp) / "w.pt", model, {}).stat().st_size
    total = time.perf_counter() - clock["start"] - clock["checks"]
    final = evaluate(model, body, task, check, roll).scores.rates()["reached"]
    rate = dict((m[0], m[2]) for m in result.metrics)["samples_per_s"]
    print(
        f"recipe: {study} {label!r}: {total:.0f} s of training, {final:.2%} reached at the end ({rate:,.0f} samples/s)"
    )
    if reached_at:
        epoch, seconds, got = reached_at[0]
        print(
            f"training to >= {100 * REACHED:.1f} % reached: {seconds:.0f} s ({epoch} epochs, {got:.2%}); "
            f"target <= {TRAIN_TARGET_S:.0f} s: {'PASS' if seconds <= TRAIN_TARGET_S else 'FAIL'}"
        )
    else:
        print(f"training to >= {REACHED:.1%} reached: not met in {int(clock['epochs'])} epochs: FAIL")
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
    ap.add_argument("--n-check", type=int, default=3_000, help="tune-stream tasks scored after each epoch")
    ap.add_argument("--study", type=Path, default=Path("studies/tables/table1.toml"), help="the recipe's study file")
    ap.add_argument("--label", default="posture-to-posture", help="the recipe's run label (seed 0)")
    ap.add_argument("--n-planner", type=int, default=2_000)
    args = ap.parse_args()
    main(args.n_eval, args.n_check, args.study, args.label, args.n_planner)

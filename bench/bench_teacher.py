"""Benchmark: a 45,000-trajectory posture-to-posture teacher set via ``NF1Planner.plan``.

Why: training the networks needs tens of thousands of planner trajectories (DESIGN §4,
§6); the target is ≤ 5 min on all cores. The map is built first into a fresh cache and
timed separately; the numpy figure is *extrapolated* from ``reference.plan_one`` on a
small sample (running it on 45,000 tasks would take over an hour).
Run: ``.venv/bin/python bench/bench_teacher.py [--n 45000] [--threads 2]``.
"""

from __future__ import annotations

import argparse
import os

import numba
import numpy as np

from _common import fmt, free_map, fresh_cache, setup, summary, timed
from callosum.plugins.two_arm_planar.planners.nf1 import NF1Config, NF1Planner
from callosum.plugins.two_arm_planar import reference


def main(n: int = 45_000, threads: int = 0, n_numpy: int = 10, seed: int = 0) -> None:
    """Print wall time and trajectories/s for ``n`` plans, vs the extrapolated numpy time."""
    threads = threads or os.cpu_count() or 1
    numba.set_num_threads(threads)
    body, task, problems = setup(n, seed)
    planner = NF1Planner(NF1Config())
    with fresh_cache():
        (cmap, _), map_s = timed(lambda: free_map(body, planner.config.resolution))
        planner.plan(body, task, {k: v[:4] for k, v in problems.items()})  # load / compile
        traj, wall = timed(lambda: planner.plan(body, task, problems))
    final = traj.final()
    reached = float(np.mean(np.max(np.abs(final - problems["goal"]), axis=1) <= task.config.tolerance))
    _, hit, _ = body.polyline_check(traj.postures, traj.lengths)
    numpy_each = []
    for i in range(n_numpy):
        _, dt = timed(
            lambda: reference.plan_one(
                problems["start"][i],
                problems["goal"][i],
                cmap.free,
                cmap.lo,
                cmap.width,
                planner.config.eta,
                planner.config.cell_step,
                body.length,
                planner.config.max_steps,
            )
        )
        numpy_each.append(dt)
    numpy_total = float(np.mean(numpy_each)) * n
    print(
        f"{n:,} hard p2p tasks, {threads} numba threads: reached {reached:.2%}, "
        f"colliding {int(np.sum(hit >= 0))}, "
        f"{int(traj.steps.sum()):,} teacher steps; map build (fresh cache) {fmt(map_s)}"
    )
    print(
        f"numpy baseline: reference.plan_one, mean {np.mean(numpy_each) * 1000:.3g} ms/plan over "
        f"{n_numpy} tasks, one process, extrapolated x{n:,} = {numpy_total:.0f} s"
    )
    summary(
        f"teacher set ({n:,} trajectories, {n / wall:,.0f} traj/s)",
        wall,
        numpy_total,
        target=300.0,
        slow_note="numpy, extrapolated",
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=45_000, help="number of trajectories")
    ap.add_argument("--threads", type=int, default=0, help="numba threads (0 = all cores)")
    ap.add_argument("--n-numpy", type=int, default=10, help="tasks for the numpy extrapolation")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    main(a.n, a.threads, a.n_numpy, a.seed)

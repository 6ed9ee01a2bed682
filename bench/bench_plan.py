"""Benchmark: one full posture-to-posture NF1 plan (map cached), numba vs numpy.

Why: the teacher set is tens of thousands of plans (DESIGN §4, §9: the dissertation's
planner took 220 ms); the target is ≤ 10 ms median per plan. The numba figure is
``two_arm_planar.planners.nf1_kernels.plan_one`` called once per task on one thread
with reused work arrays; the numpy one is ``reference.plan_one`` on the first few of
the same tasks.
Run: ``.venv/bin/python bench/bench_plan.py``.
"""

from __future__ import annotations

import argparse
from collections import Counter

import numba
import numpy as np

from _common import Work, free_map, fresh_cache, median, setup, summary, timed
from callosum.plugins.two_arm_planar.planners import nf1_kernels as NK
from callosum.plugins.two_arm_planar.planners.nf1 import NF1Config
from callosum.plugins.two_arm_planar.planners.touch_data import EMPTY_FIELDS, EMPTY_INDEX
from callosum.plugins.two_arm_planar import reference


def main(n_numba: int = 200, n_numpy: int = 10, seed: int = 0) -> None:
    """Print median ms per plan for both versions on random-but-hard tasks."""
    numba.set_num_threads(1)
    body, _, problems = setup(n_numba, seed)
    cfg = NF1Config()
    with fresh_cache():
        cmap, free = free_map(body, cfg.resolution)
    w = Work(free.size, cfg.max_steps)
    grid, geom = NK.grid_of(cmap), NK.geometry_of(body)
    touch, walk = NK.Touch(EMPTY_FIELDS, EMPTY_INDEX, 0.0, 0.0, 8), NK.Steps(cfg.eta, cfg.cell_step, cfg.max_steps)
    work = NK.Work(w.value, w.stamp, w.entry, w.queue, w.path, w.place)

    def numba_plan(i: int) -> tuple[int, int]:
        return NK.plan_one(
            problems["start"][i], problems["goal"][i], np.nan, w.tag(), grid, geom, touch, walk, work, w.out_q, w.out_p
        )

    numba_plan(0)  # load / compile
    numba_s, status, steps = [], Counter(), []
    for i in range(n_numba):
        (n_pts, st), dt = timed(lambda: numba_plan(i))
        numba_s.append(dt)
        status[NK.STATUS_NAMES[st]] += 1
        steps.append(n_pts - 1)
    numpy_s, numpy_status = [], Counter()
    for i in range(n_numpy):
        (_, _, st), dt = timed(
            lambda: reference.plan_one(
                problems["start"][i],
                problems["goal"][i],
                cmap.free,
                cmap.lo,
                cmap.width,
                cfg.eta,
                cfg.cell_step,
                body.length,
                cfg.max_steps,
            )
        )
        numpy_s.append(dt)
        numpy_status[NK.STATUS_NAMES[st]] += 1
    print(
        f"numba: {n_numba} hard tasks, 1 thread, status {dict(status)}, median {median(steps):.0f} steps, "
        f"p90 {np.percentile(numba_s, 90) * 1000:.3g} ms; numpy: first {n_numpy} tasks, "
        f"status {dict(numpy_status)}"
    )
    summary("p2p NF1 plan, median per plan", median(numba_s), median(numpy_s), target=0.010, unit="ms")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=200, help="tasks for the numba timing")
    ap.add_argument("--n-numpy", type=int, default=10, help="tasks for the numpy timing")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    main(a.n, a.n_numpy, a.seed)

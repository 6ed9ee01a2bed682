"""Benchmark: one full NF1 wavefront over the 32⁴ free map, numba BFS vs numpy frontier BFS.

Why: the wavefront is the planner's inner cost (DESIGN §4); seeds are single goal cells
(the free cells of random-but-hard goal postures), no early stop, median over the goals.
Run: ``.venv/bin/python bench/bench_bfs.py``.
"""

from __future__ import annotations

import argparse

import numpy as np

from _common import Work, free_map, fresh_cache, median, setup, summary, timed, times
from callosum.plugins.two_arm_planar.planners import nf1_kernels as NK
from callosum.plugins.two_arm_planar import reference


def main(n_goals: int = 20, seed: int = 0) -> None:
    """Print median full-wavefront time over ``n_goals`` goal cells for both versions."""
    body, _, problems = setup(4 * n_goals, seed)
    with fresh_cache():
        cmap, free = free_map(body)
    cells = np.unique(cmap.cell_of(problems["goal"]) @ (cmap.resolution ** np.arange(3, -1, -1)))
    goals = [int(c) for c in cells if free[c]][:n_goals]
    w = Work(free.size)
    r = cmap.resolution
    links = NK.links_of(free, r)

    def numba_bfs(c: int) -> None:
        NK.wavefront(links, np.array([c]), 1, w.entry, w.tag(), r, w.value, w.stamp, w.queue, w.place, False)

    numba_s, numpy_s, same = [], [], True
    times(lambda: numba_bfs(goals[0]), 0, warmup=1)  # load / compile
    for c in goals:
        numba_s += times(lambda: numba_bfs(c), 1, warmup=0)
        nb_values = np.where(w.stamp == w.last_tag, w.value, -1)
        values, dt = timed(lambda: reference.wavefront(cmap.free, np.array([c])))
        numpy_s.append(dt)
        same &= bool(np.array_equal(nb_values, values.ravel()))
    print(f"{len(goals)} goal cells, {int(cmap.free.sum()):,} free cells of {free.size:,}; values identical: {same}")
    summary("full NF1 wavefront (32^4)", median(numba_s), median(numpy_s), unit="ms")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--goals", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    main(a.goals, a.seed)

"""Benchmark: what an NF1 plan reads, against the reads it made before (issue 31).

Why: the wavefront is a posture plan's inner cost, a plan used to certify a line from its
start to every free cell around it (up to 81, with the exact geometry) where the
wavefront needs only the first one it meets, and a self-touch plan used to copy its
sensor's whole field (one value per cell of the 32⁴ map) into the work arrays before a
descent of a few dozen cells. All three now read less: the wavefront takes each cell's
free neighbours from one byte (``Grid.links``) instead of dividing the cell index into
its coordinates and reading the map, the start's cells are certified one by one as the
wavefront meets them (``visibility.linking_shell``), and the descent reads the field
itself (``nf1_kernels.level``). The baselines are the kernels as they were: the wavefront
that divides is the generic ``nf1_grid`` planner's (the same visiting order, any joint
count); every start cell certified first (``linked_cells``) and the unpacking live here
only. One thread, the same tasks both
ways, alternating, best of ``--repeats``; every cell path is compared. Posture tasks from
their starts (a teacher set's) and from a random step along the task's nf1 plan (a
relabelling round's branch points: shorter wavefronts).
Run: ``.venv/bin/python bench/bench_planner_reads.py [--n 3000]``.
"""

from __future__ import annotations

import argparse

import numba as nb
import numpy as np

from _common import alternating, fresh_cache, setup
from callosum.framework.plan.cmaps import config_space_map
from callosum.plugins.planners.nf1_grid import _wavefront as dividing_wavefront
from callosum.plugins.tasks.self_touching import SelfTouching, SelfTouchingConfig
from callosum.plugins.two_arm_planar.planners import nf1_kernels as K
from callosum.plugins.two_arm_planar.planners.nf1_kernels.visibility import linked_cells
from callosum.plugins.two_arm_planar.planners.nf1 import NF1Config, NF1Planner
from callosum.plugins.two_arm_planar.planners.touch_data import sensors_per_side, touch_data
from callosum.plugins.two_arm_planar.touch import nearest_sensor_index


@nb.njit(cache=True)
def path_hash(path, n):
    """One number for the cell path ``path[:n]`` (its length and cells, in order)."""
    h = np.int64(n)
    for j in range(n):
        h = h * np.int64(1000003) + path[j]
    return h


@nb.njit(cache=True)
def posture_paths(starts, goals, grid, geom, work, tag0, paths, before):
    """Each task's NF1 cell path (``posture_path``'s, or as before: every start cell
    certified first, the wavefront that divides); a hash of each path into ``paths``."""
    strides = np.array([grid.r**3, grid.r**2, grid.r, 1])
    pts, x, cen, cand = np.empty((6, 2)), np.empty(4), np.empty(4), np.empty(7**4, dtype=np.int64)
    scratch, final = (pts, x, cen, cand), np.empty(4)
    no_field, no_index = np.empty(0, dtype=np.uint8), np.empty(0, dtype=np.int32)
    for i in range(starts.shape[0]):
        tag = tag0 + i
        if before:
            n_goal = linked_cells(goals[i], grid, geom, pts, x, cen, cand)
            seeds = cand[:n_goal].copy()
            for s in range(linked_cells(starts[i], grid, geom, pts, x, cen, cand)):
                work.entry[cand[s]] = tag
            first = dividing_wavefront(
                grid.free, seeds, work.entry, tag, grid.r, strides, work.value, work.stamp, work.queue
            )
            n = K.descend(first, tag, grid.r, work.value, work.stamp, no_field, no_index, work.path)
        else:
            n = K.posture_path(starts[i], goals[i], tag, grid, geom, work, final, scratch)[0]
        paths[i] = path_hash(work.path, n)


@nb.njit(cache=True)
def touch_paths(starts, arcs, grid, geom, touch, work, tag0, paths, before):
    """Each task's cell path down its sensor's field (``touch_path``'s cells, or the field
    first unpacked into the work arrays, as before); a hash of each path into ``paths``."""
    pts, x, cen, cand = np.empty((6, 2)), np.empty(4), np.empty(4), np.empty(7**4, dtype=np.int64)
    scratch, final = (pts, x, cen, cand), np.empty(4)
    no_field, no_index = np.empty(0, dtype=np.uint8), np.empty(0, dtype=np.int32)
    for i in range(starts.shape[0]):
        tag = tag0 + i
        sensor = nearest_sensor_index(arcs[i], touch.per_side)
        if before:
            n_start = linked_cells(starts[i], grid, geom, pts, x, cen, cand)
            for c in range(touch.index.shape[0]):
                if touch.index[c] >= 0 and touch.fields[sensor, touch.index[c]] != 255:
                    work.stamp[c] = tag
                    work.value[c] = touch.fields[sensor, touch.index[c]]
            best = -1
            for e in range(n_start):
                c = cand[e]
                if work.stamp[c] == tag and (best < 0 or work.value[c] < work.value[best]):
                    best = c
            n = 0 if best < 0 else K.descend(best, tag, grid.r, work.value, work.stamp, no_field, no_index, work.path)
        else:
            n = K.touch_path(starts[i], arcs[i], sensor, tag, grid, geom, touch, work, final, scratch)[0]
        paths[i] = path_hash(work.path, n)


def main(n: int = 3000, repeats: int = 3, seed: int = 0) -> None:
    """Print each kind of cell path's best time both ways and whether they agree."""
    nb.set_num_threads(1)
    body, p2p, problems = setup(n, seed)
    touches = SelfTouching(SelfTouchingConfig(), body).sample(body, n, np.random.default_rng(seed))
    with fresh_cache():
        grid = K.grid_of(config_space_map(body, 32))
        data = touch_data(body, 32)
    geom, radius = K.geometry_of(body), body.config.sensor_radius
    touch = K.Touch(data.fields, data.index, radius, 0.25 * radius, sensors_per_side(body))
    work = K.work_arrays(grid.free.size)
    goals = np.ascontiguousarray(p2p.goal_postures(body, problems))
    with fresh_cache():  # part-way starts, like a relabelling round's branch points: a step along each plan
        plans = NF1Planner(NF1Config()).plan(body, p2p, problems)
    step = np.random.default_rng(seed).integers(0, np.maximum(plans.lengths - 1, 1))
    part_way = np.ascontiguousarray(plans.postures[np.arange(n), step])
    kinds = {
        "posture cell paths": lambda rows, *rest: posture_paths(
            problems["start"][rows], goals[rows], grid, geom, work, *rest
        ),
        "posture cell paths from part-way": lambda rows, *rest: posture_paths(
            part_way[rows], goals[rows], grid, geom, work, *rest
        ),
        "self-touch cell paths": lambda rows, *rest: touch_paths(
            touches["start"][rows], np.asarray(touches["target_pos"], dtype=float)[rows], grid, geom, touch, work, *rest
        ),
    }
    tags = iter(range(1, 1 << 30, n))
    rows, every = [], np.arange(n)
    for name, paths in kinds.items():
        out = {b: np.zeros(n, dtype=np.int64) for b in (False, True)}
        for before in (False, True):  # load / compile
            paths(every[:4], next(tags), out[before][:4], before)
        (_, now), (_, then) = alternating(
            [lambda b=b: paths(every, next(tags), out[b], b) for b in (False, True)], repeats
        )
        same = bool(np.array_equal(out[False], out[True]))
        rows.append((name, now, then, same))
        print(
            f"{name} ({n} tasks, 1 thread), best of {repeats}: {now:.3f} s vs {then:.3f} s before: "
            f"{then / now:.2f}x; paths identical: {same}"
        )
    parts = ", ".join(f"{name} {then / now:.2f}x" for name, now, then, _ in rows)
    print(f"planner reads: {parts} faster than before; paths {'identical' if all(r[3] for r in rows) else 'DIFFER'}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=3000, help="tasks of each kind")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    main(a.n, a.repeats, a.seed)

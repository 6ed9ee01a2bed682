"""One plan, and a batch of plans in parallel with per-thread work arrays; the tasks of a
batch that share a goal posture share its wavefront (:func:`goal_groups`)."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from callosum.plugins.two_arm_planar.planners.nf1_kernels.grid import cell, centre
from callosum.plugins.two_arm_planar.planners.nf1_kernels.smoothing import smooth
from callosum.plugins.two_arm_planar.planners.nf1_kernels.status import NO_GOAL_CELL, OK
from callosum.plugins.two_arm_planar.planners.nf1_kernels.touch import touch_path
from callosum.plugins.two_arm_planar.planners.nf1_kernels.wavefront import cell_path, goal_front, work_arrays
from callosum.plugins.two_arm_planar.touch import nearest_sensor_index


@nb.njit(cache=True)
def scratch_arrays():
    """A plan's small scratch arrays: segment points, a posture, a cell centre, a shell's cells."""
    return np.empty((6, 2)), np.empty(4), np.empty(4), np.empty(7**4, dtype=np.int64)


@nb.njit(cache=True)
def plan_one(start, goal, arc, tag, grid, geom, touch, steps, work, out_q, out_p):
    """Plan one movement, to a goal posture or (arc is not NaN) to a touch target.

    ``grid``, ``geom``, ``touch`` and ``steps`` are the read-only :class:`Grid`,
    :class:`Geometry`, :class:`Touch` and :class:`Steps`; ``work`` a thread's
    :class:`Work`, labelled with ``tag`` (new per call). Returns (number of postures,
    status); a failed plan is the start posture alone.
    """
    scratch, front = scratch_arrays(), np.zeros(2, dtype=np.int64)
    if math.isnan(arc) and goal_front(goal, tag, grid, geom, work, scratch, front) == 0:
        return finish(start, start, 0, NO_GOAL_CELL, -1, grid, geom, steps, work, out_q, out_p, scratch)
    return plan_on(start, goal, arc, tag, tag, grid, geom, touch, steps, work, out_q, out_p, scratch, front)


@nb.njit(cache=True)
def plan_on(start, goal, arc, entry_tag, tag, grid, geom, touch, steps, work, out_q, out_p, scratch, front):
    """:func:`plan_one` on a goal posture's wavefront ``front`` (:func:`goal_front`, with
    ``tag``; unused for a touch target), which the plan may grow on."""
    final = np.empty(4)
    if math.isnan(arc):
        n_cells, status, goal_cell = cell_path(start, goal, entry_tag, tag, grid, geom, work, final, scratch, front)
    else:
        sensor = nearest_sensor_index(arc, touch.per_side)
        n_cells, status, goal_cell = touch_path(start, arc, sensor, tag, grid, geom, touch, work, final, scratch)
    return finish(start, final, n_cells, status, goal_cell, grid, geom, steps, work, out_q, out_p, scratch)


@nb.njit(cache=True)
def finish(start, final, n_cells, status, goal_cell, grid, geom, steps, work, out_q, out_p, scratch):
    """The smoothed plan along ``work.path[:n_cells]`` to ``final``, or (status not OK)
    the start posture alone; returns (number of postures, status)."""
    if status != OK:
        out_q[0, :] = start
        out_p[0, :] = start
        return 1, status
    P = np.empty((n_cells + 1, 4))
    for i in range(n_cells):
        centre(work.path[i], grid, P[i])
    P[n_cells, :] = final
    return smooth(
        start, P, n_cells + 1, grid, geom, steps, cell(start, grid), goal_cell, out_q, out_p, scratch[0], scratch[1]
    )


def goal_groups(goals: np.ndarray, arcs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The tasks grouped by goal: ``order`` (n,) and group g = ``order[bounds[g]:bounds[g + 1]]``,
    the tasks with one goal posture (bit for bit) together, each touch target alone;
    groups in the order of their first task, tasks in their own order."""
    n = len(goals)
    label = np.arange(n)
    posture = np.isnan(arcs)
    if posture.any():
        rows = np.ascontiguousarray(goals[posture]).view(np.dtype((np.void, goals.dtype.itemsize * goals.shape[1])))
        _, first, inverse = np.unique(rows.ravel(), return_index=True, return_inverse=True)
        label[posture] = label[posture][first][inverse.ravel()]
    order = np.argsort(label, kind="stable")
    ordered = label[order]
    bounds = np.flatnonzero(np.r_[True, ordered[1:] != ordered[:-1], True]) if n else np.zeros(1, dtype=np.int64)
    return order, bounds


def plan_batch(starts, goals, arcs, grid, geom, touch, steps, threads):  # type: ignore[no-untyped-def]
    """Plan every task (:func:`plan_one`'s plan each), the tasks that share a goal
    posture on one wavefront. Returns postures and targets (n, max_steps + 1, 4)
    NaN-padded, lengths and statuses (n,)."""
    order, bounds = goal_groups(goals, arcs)
    return plan_groups(starts, goals, arcs, order, bounds, grid, geom, touch, steps, threads)


@nb.njit(cache=True, parallel=True)
def plan_groups(starts, goals, arcs, order, bounds, grid, geom, touch, steps, threads):
    """:func:`plan_batch`'s plans, a group of tasks (:func:`goal_groups`) at a time per
    thread, on one set of work arrays per thread reused via per-task tags."""
    n = starts.shape[0]
    cells = grid.free.shape[0]
    out_q = np.full((n, steps.max_steps + 1, 4), np.nan)
    out_p = np.full((n, steps.max_steps + 1, 4), np.nan)
    lengths = np.zeros(n, dtype=np.int64)
    status = np.zeros(n, dtype=np.int64)
    n_groups = bounds.shape[0] - 1
    workers = min(threads, n_groups)
    for w in nb.prange(workers):
        work, scratch, front = work_arrays(cells), scratch_arrays(), np.zeros(2, dtype=np.int64)
        for g in range(w, n_groups, workers):
            lead = order[bounds[g]]
            tag = lead + 1  # the group's wavefront; each task's own tag marks its entries
            seeded = not math.isnan(arcs[lead]) or goal_front(goals[lead], tag, grid, geom, work, scratch, front) > 0
            for j in range(bounds[g], bounds[g + 1]):
                i = order[j]
                q, p = out_q[i], out_p[i]
                if seeded:
                    task = (starts[i], goals[i], arcs[i], i + 1, tag)
                    lengths[i], status[i] = plan_on(*task, grid, geom, touch, steps, work, q, p, scratch, front)
                else:
                    lengths[i], status[i] = finish(
                        starts[i], starts[i], 0, NO_GOAL_CELL, -1, grid, geom, steps, work, q, p, scratch
                    )
    return out_q, out_p, lengths, status

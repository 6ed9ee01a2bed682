"""One plan, and a batch of plans in parallel with per-thread work arrays."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from callosum.plugins.two_arm_planar.planners.nf1_kernels.grid import cell, centre
from callosum.plugins.two_arm_planar.planners.nf1_kernels.smoothing import smooth
from callosum.plugins.two_arm_planar.planners.nf1_kernels.status import OK
from callosum.plugins.two_arm_planar.planners.nf1_kernels.touch import touch_path
from callosum.plugins.two_arm_planar.planners.nf1_kernels.wavefront import posture_path, work_arrays
from callosum.plugins.two_arm_planar.touch import nearest_sensor_index


@nb.njit(cache=True)
def plan_one(start, goal, arc, tag, grid, geom, touch, steps, work, out_q, out_p):
    """Plan one movement, to a goal posture or (arc is not NaN) to a touch target.

    ``grid``, ``geom``, ``touch`` and ``steps`` are the read-only :class:`Grid`,
    :class:`Geometry`, :class:`Touch` and :class:`Steps`; ``work`` a thread's
    :class:`Work`, labelled with ``tag`` (new per call). Returns (number of postures,
    status); a failed plan is the start posture alone.
    """
    scratch = (np.empty((6, 2)), np.empty(4), np.empty(4), np.empty(7**4, dtype=np.int64))
    final = np.empty(4)
    if math.isnan(arc):
        n_cells, status, goal_cell = posture_path(start, goal, tag, grid, geom, work, final, scratch)
    else:
        sensor = nearest_sensor_index(arc, touch.per_side)
        n_cells, status, goal_cell = touch_path(start, arc, sensor, tag, grid, geom, touch, work, final, scratch)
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


@nb.njit(cache=True, parallel=True)
def plan_batch(starts, goals, arcs, grid, geom, touch, steps, threads):
    """Plan every task; one set of work arrays per thread, reused via per-task tags.

    Returns postures and targets (n, max_steps + 1, 4) NaN-padded, lengths and statuses (n,).
    """
    n = starts.shape[0]
    cells = grid.free.shape[0]
    out_q = np.full((n, steps.max_steps + 1, 4), np.nan)
    out_p = np.full((n, steps.max_steps + 1, 4), np.nan)
    lengths = np.zeros(n, dtype=np.int64)
    status = np.zeros(n, dtype=np.int64)
    workers = min(threads, n)
    for w in nb.prange(workers):
        work = work_arrays(cells)
        for i in range(w, n, workers):
            lengths[i], status[i] = plan_one(
                starts[i], goals[i], arcs[i], i + 1, grid, geom, touch, steps, work, out_q[i], out_p[i]
            )
    return out_q, out_p, lengths, status

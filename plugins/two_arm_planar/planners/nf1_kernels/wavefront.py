"""NF1 wavefront over the free cells, its fixed-order descent, and the cell path to a goal posture.

The work arrays are per thread and reused across tasks with a *tag* per task
(``stamp[c] == tag`` means "labelled in this task"), so no 1 M-cell reset is paid per plan;
a descent down a self-touch field reads the field itself (:func:`level`), so no plan
copies a field into them either.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from callosum.plugins.two_arm_planar.planners.nf1_kernels.grid import cell
from callosum.plugins.two_arm_planar.planners.nf1_kernels.status import NO_GOAL_CELL, NO_START_CELL, OK, UNREACHABLE
from callosum.plugins.two_arm_planar.planners.nf1_kernels.visibility import linked, linked_cells, linking_shell


class Work(NamedTuple):
    """One thread's work arrays, one entry per cell (valid where ``stamp == tag``)."""

    value: np.ndarray  # int32 NF1 values
    stamp: np.ndarray  # int32 tag of the task that labelled the cell
    entry: np.ndarray  # int32: == tag marks the cells the start posture reaches
    queue: np.ndarray  # int64 breadth-first queue
    path: np.ndarray  # int64 descent cells


@nb.njit(cache=True)
def work_arrays(cells):
    """Fresh :class:`Work` for a grid of ``cells`` cells (tags start at 1)."""
    return Work(
        np.zeros(cells, dtype=np.int32),
        np.zeros(cells, dtype=np.int32),
        np.zeros(cells, dtype=np.int32),
        np.empty(cells, dtype=np.int64),
        np.empty(cells, dtype=np.int64),
    )


@nb.njit(cache=True)
def wavefront(links, seeds, n_seeds, entry, tag, r, value, stamp, queue, stop_early):
    """Breadth-first NF1 values from the seed cells over free cells (8 face neighbours,
    ``links`` as :attr:`Grid.links`, visited joint 0 … 3, − before +).

    With ``stop_early`` it stops at the first cell with ``entry[c] == tag`` and returns
    it (the reachable entry with the lowest value); otherwise labels the whole component
    and returns -1. Cells with ``stamp == tag`` hold valid ``value``s.
    """
    tail = seeded(seeds, n_seeds, tag, value, stamp, queue)
    return grow(links, entry, tag, r, value, stamp, queue, 0, tail, stop_early, False)[0]


@nb.njit(cache=True)
def seeded(seeds, n_seeds, tag, value, stamp, queue):
    """The wavefront's queue of its seed cells (value 0); returns its length."""
    tail = 0
    for s in range(n_seeds):
        c = seeds[s]
        if stamp[c] != tag:
            stamp[c] = tag
            value[c] = 0
            queue[tail] = c
            tail += 1
    return tail


@nb.njit(cache=True)
def grow(links, entry, tag, r, value, stamp, queue, head, tail, stop_early, past_head):
    """:func:`wavefront`'s growth from the queue ``queue[head:tail]``; returns (the entry
    it stopped at or -1, head, tail), ``queue[head]`` being that entry, not yet grown
    from. Called again with ``past_head`` it grows on from there as if it had not stopped
    (a cell that turned out not to be an entry)."""
    offset = np.array([-r * r * r, r * r * r, -r * r, r * r, -r, r, -1, 1])
    while head < tail:
        c = queue[head]
        if stop_early and entry[c] == tag and not past_head:
            return c, head, tail
        past_head = False
        head += 1
        v = value[c] + 1
        m = links[c]
        b = 0
        while m:
            if m & 1:
                nb_ = c + offset[b]
                if stamp[nb_] != tag:
                    stamp[nb_] = tag
                    value[nb_] = v
                    queue[tail] = nb_
                    tail += 1
            m >>= 1
            b += 1
    return -1, head, tail


@nb.njit(cache=True, inline="always")
def level(c, tag, value, stamp, field, index):
    """Cell c's NF1 value, −1 where it has none: from the tagged work arrays, or, when
    ``field`` is not empty, straight from that field (one sensor's row of
    :attr:`Touch.fields`, 255 = none; cell c's column is ``index[c]``)."""
    if field.shape[0] > 0:
        ix = index[c]
        return -1 if ix < 0 or field[ix] == 255 else np.int64(field[ix])
    return np.int64(value[c]) if stamp[c] == tag else -1


@nb.njit(cache=True)
def descend(start_cell, tag, r, value, stamp, field, index, path):
    """Cells from ``start_cell`` down to a value-0 cell (values by :func:`level`),
    trying joints 0..3, − before +."""
    stride = np.array([r * r * r, r * r, r, 1])
    c = start_cell
    n = 0
    path[n] = c
    n += 1
    while level(c, tag, value, stamp, field, index) > 0:
        v = level(c, tag, value, stamp, field, index) - 1
        moved = False
        for k in range(4):
            i = (c // stride[k]) % r
            for d in (-1, 1):
                if (d < 0 and i == 0) or (d > 0 and i == r - 1):
                    continue
                nb_ = c + d * stride[k]
                if level(nb_, tag, value, stamp, field, index) == v:
                    c = nb_
                    moved = True
                    break
            if moved:
                break
        path[n] = c
        n += 1
    return n


@nb.njit(cache=True)
def posture_path(start, goal, tag, grid, geom, work, final, scratch):
    """NF1 cell path from the start to the goal posture, into ``work.path``; returns
    (cells, status, goal cell) and puts the exact goal in ``final``."""
    pts, x, cen, cand = scratch
    n_goal = linked_cells(goal, grid, geom, pts, x, cen, cand)
    if n_goal == 0:
        return 0, NO_GOAL_CELL, -1
    seeds = cand[:n_goal].copy()
    n_near = linking_shell(start, grid, geom, pts, x, cen, cand)
    if n_near == 0:
        return 0, NO_START_CELL, -1
    for s in range(n_near):  # the start's linked cells among them are the entries, certified as met
        work.entry[cand[s]] = tag
    value, stamp, queue = work.value, work.stamp, work.queue
    head, tail = 0, seeded(seeds, n_goal, tag, value, stamp, queue)
    past = False
    while True:
        first, head, tail = grow(grid.links, work.entry, tag, grid.r, value, stamp, queue, head, tail, True, past)
        if first < 0:
            return 0, UNREACHABLE, -1
        if linked(start, first, grid, geom, pts, x, cen):
            break
        past = True
    final[:] = goal
    no_field, no_index = np.empty(0, dtype=np.uint8), np.empty(0, dtype=np.int32)
    n_cells = descend(first, tag, grid.r, work.value, work.stamp, no_field, no_index, work.path)
    return n_cells, OK, cell(goal, grid)

"""NF1 wavefront over the free cells, its fixed-order descent, and the cell path to a goal posture.

The work arrays are per thread and reused across tasks with a *tag* per task
(``stamp[c] == tag`` means "labelled in this task"), so no 1 M-cell reset is paid per plan;
a descent down a self-touch field reads the field itself (:func:`level`), so no plan
copies a field into them either.

A wavefront grows from the goal and depends on nothing else, so the tasks that share a
goal posture share one (:func:`goal_front`): it grows as far as the farthest of their
starts needs, each start entering where its own wavefront would have let it in
(:func:`entry_cell`; the wavefront's order is kept in ``Work.place``). A relabelling
round's branch points share goals, six seeds drawing from one row's training tasks.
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
    entry: np.ndarray  # int32: == a task's own tag marks the cells its start posture may enter by
    queue: np.ndarray  # int64 breadth-first queue
    path: np.ndarray  # int64 descent cells
    place: np.ndarray  # int32: the cell's position in ``queue`` (the wavefront's order)


@nb.njit(cache=True)
def work_arrays(cells):
    """Fresh :class:`Work` for a grid of ``cells`` cells (tags start at 1)."""
    return Work(
        np.zeros(cells, dtype=np.int32),
        np.zeros(cells, dtype=np.int32),
        np.zeros(cells, dtype=np.int32),
        np.empty(cells, dtype=np.int64),
        np.empty(cells, dtype=np.int64),
        np.empty(cells, dtype=np.int32),
    )


@nb.njit(cache=True)
def wavefront(links, seeds, n_seeds, entry, tag, r, value, stamp, queue, place, stop_early):
    """Breadth-first NF1 values from the seed cells over free cells (8 face neighbours,
    ``links`` as :attr:`Grid.links`, visited joint 0 … 3, − before +).

    With ``stop_early`` it stops at the first cell with ``entry[c] == tag`` and returns
    it (the reachable entry with the lowest value); otherwise labels the whole component
    and returns -1. Cells with ``stamp == tag`` hold valid ``value``s and ``place``s.
    """
    tail = seeded(seeds, n_seeds, tag, value, stamp, queue, place)
    return grow(links, entry, tag, tag, r, value, stamp, queue, place, 0, tail, stop_early, False)[0]


@nb.njit(cache=True)
def seeded(seeds, n_seeds, tag, value, stamp, queue, place):
    """The wavefront's queue of its seed cells (value 0); returns its length."""
    tail = 0
    for s in range(n_seeds):
        c = seeds[s]
        if stamp[c] != tag:
            stamp[c] = tag
            value[c] = 0
            place[c] = tail
            queue[tail] = c
            tail += 1
    return tail


@nb.njit(cache=True)
def grow(links, entry, entry_tag, tag, r, value, stamp, queue, place, head, tail, stop_early, past_head):
    """:func:`wavefront`'s growth from the queue ``queue[head:tail]``, stopping (with
    ``stop_early``) at a cell with ``entry[c] == entry_tag``; returns (the entry it stopped
    at or -1, head, tail), ``queue[head]`` being that entry, not yet grown from. Called
    again with ``past_head`` it grows on from there as if it had not stopped (a cell that
    turned out not to be an entry)."""
    offset = np.array([-r * r * r, r * r * r, -r * r, r * r, -r, r, -1, 1])
    while head < tail:
        c = queue[head]
        if stop_early and entry[c] == entry_tag and not past_head:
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
                    place[nb_] = tail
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
def goal_front(goal, tag, grid, geom, work, scratch, front):
    """The wavefront of a goal posture, seeded with its linked cells (value 0) and not yet
    grown: ``front`` (2,) ← its queue's head and tail. Returns how many cells seed it (0:
    the goal reaches none)."""
    pts, x, cen, cand = scratch
    n_goal = linked_cells(goal, grid, geom, pts, x, cen, cand)
    front[0] = 0
    front[1] = seeded(cand, n_goal, tag, work.value, work.stamp, work.queue, work.place)
    return n_goal


@nb.njit(cache=True)
def entry_cell(start, entry_tag, tag, grid, geom, work, scratch, front):
    """Where the start enters the wavefront ``front`` (:func:`goal_front`, grown on as far
    as needed, ``front`` updated): the first cell of the start's shell, in the wavefront's
    order, whose centre the start reaches. The same cell however far the wavefront had
    grown for other starts: the shell's cells it has labelled are tried in their order
    (``place``) before it grows on, stopping at the rest (``entry == entry_tag``).
    Returns (that cell, OK) or (-1, NO_START_CELL or UNREACHABLE)."""
    pts, x, cen, cand = scratch
    n_near = linking_shell(start, grid, geom, pts, x, cen, cand)
    if n_near == 0:
        return -1, NO_START_CELL
    stamp, place = work.stamp, work.place
    met = 0  # the labelled cells first (a shell holds at most 7⁴ − 5⁴ cells) ...
    for s in range(n_near):
        c = cand[s]
        if stamp[c] == tag:
            cand[s] = cand[met]
            cand[met] = c
            met += 1
    for s in range(1, met):  # ... in the wavefront's order
        c, j = cand[s], s
        while j > 0 and place[cand[j - 1]] > place[c]:
            cand[j] = cand[j - 1]
            j -= 1
        cand[j] = c
    for s in range(met):
        if linked(start, cand[s], grid, geom, pts, x, cen):
            return cand[s], OK
    for s in range(met, n_near):
        work.entry[cand[s]] = entry_tag
    head, tail, past = front[0], front[1], False
    while True:
        first, head, tail = grow(
            grid.links, work.entry, entry_tag, tag, grid.r, work.value, stamp, work.queue, place, head, tail, True, past
        )
        front[0], front[1] = head, tail
        if first < 0:
            return -1, UNREACHABLE
        if linked(start, first, grid, geom, pts, x, cen):
            return first, OK
        past = True


@nb.njit(cache=True)
def cell_path(start, goal, entry_tag, tag, grid, geom, work, final, scratch, front):
    """NF1 cell path from the start to the goal whose wavefront is ``front``
    (:func:`goal_front` with ``tag``), into ``work.path``; returns (cells, status, goal
    cell) and puts the exact goal in ``final``."""
    first, status = entry_cell(start, entry_tag, tag, grid, geom, work, scratch, front)
    if status != OK:
        return 0, status, -1
    final[:] = goal
    no_field, no_index = np.empty(0, dtype=np.uint8), np.empty(0, dtype=np.int32)
    n_cells = descend(first, tag, grid.r, work.value, work.stamp, no_field, no_index, work.path)
    return n_cells, OK, cell(goal, grid)


@nb.njit(cache=True)
def posture_path(start, goal, tag, grid, geom, work, final, scratch):
    """NF1 cell path from the start to the goal posture, into ``work.path``; returns
    (cells, status, goal cell) and puts the exact goal in ``final``."""
    front = np.zeros(2, dtype=np.int64)
    if goal_front(goal, tag, grid, geom, work, scratch, front) == 0:
        return 0, NO_GOAL_CELL, -1
    return cell_path(start, goal, tag, tag, grid, geom, work, final, scratch, front)

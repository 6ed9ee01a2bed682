"""Numba kernels of the NF1 planner (DESIGN §4): wavefront, fixed-order descent, smoothing.

Cells are flat indices into the r⁴ grid, ``((i0·r + i1)·r + i2)·r + i3``. Per-thread
work arrays are reused across tasks with a *tag* per task (``stamp[c] == tag`` means
"labelled in this task"), so no 1 M-cell reset is paid per plan.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from plugins.two_arm_planar.kernels import CONTACT_EPS, posture_clearance

OK, NO_GOAL_CELL, NO_START_CELL, UNREACHABLE, STUCK, BUDGET = 0, 1, 2, 3, 4, 5
STATUS_NAMES = ("ok", "no free cell visible from goal", "no free cell visible from start",
                "goal unreachable on the grid", "stuck", "step budget used")


@nb.njit(cache=True, inline="always")
def _cell(x, lo, width, r):
    c = 0
    for k in range(4):
        i = int(math.floor((x[k] - lo) / width))
        i = min(max(i, 0), r - 1)
        c = c * r + i
    return c


@nb.njit(cache=True, inline="always")
def _centre(c, lo, width, r, out):
    for k in range(3, -1, -1):
        out[k] = lo + width * ((c % r) + 0.5)
        c //= r


@nb.njit(cache=True)
def visible(q, p, free, allowed_a, allowed_b, lo, width, r, step, length, pairs, pts, x, grid=True):
    """Is the joint-space segment q→p inside the safe set?

    Sampled every ≤ ``step`` degrees (max-norm): each sample must lie in a free cell
    (or in one of the two ``allowed`` cells, the start's and goal's own) and must not
    intersect under the exact geometry. ``grid=False`` keeps only the exact test: it
    joins the start and goal postures, which may sit in non-free cells, to the grid.
    """
    span = 0.0
    for k in range(4):
        span = max(span, abs(p[k] - q[k]))
    n = max(1, int(math.ceil(span / step - 1e-9)))
    for s in range(1, n + 1):
        f = s / n
        for k in range(4):
            x[k] = q[k] + f * (p[k] - q[k])
        c = _cell(x, lo, width, r)
        if grid and free[c] == 0 and c != allowed_a and c != allowed_b:
            return False
        if posture_clearance(x[0], x[1], x[2], x[3], length, pairs, pts) <= CONTACT_EPS:
            return False
    return True


@nb.njit(cache=True)
def _linked_cells(q, free, lo, width, r, step, length, pairs, pts, x, cen, out):
    """Free cells near q whose centre q reaches by an exactly collision-free straight line.

    Searches q's (2ρ+1)⁴ neighbourhood for ρ = 1, 2, 3 and stops at the first ρ that
    yields any: a safe posture in a narrow pocket of near cells still gets onto the grid.
    """
    base = np.empty(4, dtype=np.int64)
    for k in range(4):
        base[k] = min(max(int(math.floor((q[k] - lo) / width)), 0), r - 1)
    n = 0
    for rho in range(1, 4):
        side = 2 * rho + 1
        for d in range(side ** 4):
            dd = d
            c = 0
            inside = True
            for k in range(4):
                i = base[k] + (dd % side) - rho
                dd //= side
                if i < 0 or i >= r:
                    inside = False
                c = c * r + i
            if not inside or free[c] == 0:
                continue
            _centre(c, lo, width, r, cen)
            if visible(q, cen, free, -1, -1, lo, width, r, step, length, pairs, pts, x, False):
                out[n] = c
                n += 1
        if n > 0:
            return n
    return 0


@nb.njit(cache=True)
def wavefront(free, seeds, n_seeds, entry, tag, r, value, stamp, queue, stop_early):
    """Breadth-first NF1 values from the seed cells over free cells (8 face neighbours).

    With ``stop_early`` it stops at the first cell with ``entry[c] == tag`` and returns
    it (the reachable entry with the lowest value); otherwise labels the whole component
    and returns -1. Cells with ``stamp == tag`` hold valid ``value``s.
    """
    head = 0
    tail = 0
    for s in range(n_seeds):
        c = seeds[s]
        if stamp[c] != tag:
            stamp[c] = tag
            value[c] = 0
            queue[tail] = c
            tail += 1
    stride = np.array([r * r * r, r * r, r, 1])
    while head < tail:
        c = queue[head]
        head += 1
        if stop_early and entry[c] == tag:
            return c
        v = value[c] + 1
        for k in range(4):
            i = (c // stride[k]) % r
            if i > 0:
                nb_ = c - stride[k]
                if free[nb_] != 0 and stamp[nb_] != tag:
                    stamp[nb_] = tag
                    value[nb_] = v
                    queue[tail] = nb_
                    tail += 1
            if i < r - 1:
                nb_ = c + stride[k]
                if free[nb_] != 0 and stamp[nb_] != tag:
                    stamp[nb_] = tag
                    value[nb_] = v
                    queue[tail] = nb_
                    tail += 1
    return -1


@nb.njit(cache=True)
def descend(start_cell, tag, r, value, stamp, path):
    """Cells from ``start_cell`` down to a value-0 cell, trying joints 0..3, − before +."""
    stride = np.array([r * r * r, r * r, r, 1])
    c = start_cell
    n = 0
    path[n] = c
    n += 1
    while value[c] > 0:
        v = value[c] - 1
        moved = False
        for k in range(4):
            i = (c // stride[k]) % r
            for d in (-1, 1):
                if (d < 0 and i == 0) or (d > 0 and i == r - 1):
                    continue
                nb_ = c + d * stride[k]
                if stamp[nb_] == tag and value[nb_] == v:
                    c = nb_
                    moved = True
                    break
            if moved:
                break
        path[n] = c
        n += 1
    return n


@nb.njit(cache=True, inline="always")
def _same(a, b):
    return a[0] == b[0] and a[1] == b[1] and a[2] == b[2] and a[3] == b[3]


@nb.njit(cache=True)
def plan_one(start, goal, free, tag, lo, width, r, eta, step, length, pairs, max_steps,
             value, stamp, entry, queue, path, out_q, out_p):
    """Plan one posture-to-posture movement; returns (number of postures, status)."""
    pts = np.empty((6, 2))
    x = np.empty(4)
    cen = np.empty(4)
    cand = np.empty(7 ** 4, dtype=np.int64)
    start_own = _cell(start, lo, width, r)
    goal_own = _cell(goal, lo, width, r)
    for k in range(4):
        out_q[0, k] = start[k]
    n_goal = _linked_cells(goal, free, lo, width, r, step, length, pairs, pts, x, cen, cand)
    if n_goal == 0:
        out_p[0, :] = start
        return 1, NO_GOAL_CELL
    seeds = cand[:n_goal].copy()
    n_start = _linked_cells(start, free, lo, width, r, step, length, pairs, pts, x, cen, cand)
    if n_start == 0:
        out_p[0, :] = start
        return 1, NO_START_CELL
    for s in range(n_start):
        entry[cand[s]] = tag
    first = wavefront(free, seeds, n_goal, entry, tag, r, value, stamp, queue, True)
    if first < 0:
        out_p[0, :] = start
        return 1, UNREACHABLE
    n_cells = descend(first, tag, r, value, stamp, path)
    n_pts = n_cells + 1
    P = np.empty((n_pts, 4))
    for i in range(n_cells):
        _centre(path[i], lo, width, r, cen)
        P[i, :] = cen
    P[n_cells, :] = goal
    q = start.copy()
    j = 0
    t = 0
    while True:
        while j + 1 < n_pts and (
            visible(q, P[j + 1], free, start_own, goal_own, lo, width, r, step, length, pairs, pts, x)
            or (j + 1 == n_pts - 1 and _same(q, P[j]))  # seed centre → goal: linked exactly
        ):
            j += 1
        dist = 0.0
        for k in range(4):
            dist += (P[j, k] - q[k]) ** 2
        dist = math.sqrt(dist)
        out_p[t, :] = P[j]
        if j == n_pts - 1 and dist == 0.0:
            return t + 1, OK
        if dist == 0.0:
            return t + 1, STUCK
        if t >= max_steps:
            return t + 1, BUDGET
        if dist <= eta:
            q[:] = P[j]
        else:
            for k in range(4):
                q[k] += eta * (P[j, k] - q[k]) / dist
        t += 1
        out_q[t, :] = q


@nb.njit(cache=True, parallel=True)
def plan_batch(starts, goals, free, lo, width, r, eta, step, length, pairs, max_steps, threads):
    """Plan every task; one set of work arrays per thread, reused via per-task tags."""
    n = starts.shape[0]
    cells = free.shape[0]
    out_q = np.full((n, max_steps + 1, 4), np.nan)
    out_p = np.full((n, max_steps + 1, 4), np.nan)
    lengths = np.zeros(n, dtype=np.int64)
    status = np.zeros(n, dtype=np.int64)
    workers = min(threads, n)
    for w in nb.prange(workers):
        value = np.zeros(cells, dtype=np.int32)
        stamp = np.zeros(cells, dtype=np.int32)
        entry = np.zeros(cells, dtype=np.int32)
        queue = np.empty(cells, dtype=np.int64)
        path = np.empty(cells, dtype=np.int64)
        for i in range(w, n, workers):
            lengths[i], status[i] = plan_one(
                starts[i], goals[i], free, i + 1, lo, width, r, eta, step, length, pairs,
                max_steps, value, stamp, entry, queue, path, out_q[i], out_p[i],
            )
    return out_q, out_p, lengths, status

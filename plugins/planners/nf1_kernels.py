"""Numba kernels of the NF1 planner (DESIGN §4): wavefront, fixed-order descent, smoothing.

Cells are flat indices into the r⁴ grid, ``((i0·r + i1)·r + i2)·r + i3``. Per-thread
work arrays are reused across tasks with a *tag* per task (``stamp[c] == tag`` means
"labelled in this task"), so no 1 M-cell reset is paid per plan.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from callosum.plugins.two_arm_planar.kernels import (
    CONTACT_EPS, LEVERS, forward_point_array, posture_clearance, segment_clear,
)
from callosum.plugins.two_arm_planar.touch import arc_frame, arm_ik, nearest_sensor_index, touches_point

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

    Its cells are sampled every ≤ ``step`` degrees (max-norm): each sample must lie in a
    free cell (or in one of the two ``allowed`` cells, the start's and goal's own). The
    exact geometry is certified along the whole segment (``segment_clear``: conservative
    advancement, nothing between samples missed). ``grid=False`` keeps only the exact
    test: it joins the start and goal postures, which may sit in non-free cells, to the grid.
    """
    if grid:
        span = 0.0
        for k in range(4):
            span = max(span, abs(p[k] - q[k]))
        n = max(1, int(math.ceil(span / step - 1e-9)))
        for s in range(1, n + 1):
            f = s / n
            for k in range(4):
                x[k] = q[k] + f * (p[k] - q[k])
            c = _cell(x, lo, width, r)
            if free[c] == 0 and c != allowed_a and c != allowed_b:
                return False
    n_pairs = pairs.shape[0]
    return segment_clear(q, p, length, pairs, LEVERS, np.empty(n_pairs), np.empty(n_pairs),
                         np.empty(n_pairs), x, pts)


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
def _posture_path(start, goal, free, tag, lo, width, r, step, length, pairs,
                  value, stamp, entry, queue, path, final, scratch):
    """NF1 cell path from the start to the goal posture; returns (cells, status, goal cell)."""
    pts, x, cen, cand = scratch
    n_goal = _linked_cells(goal, free, lo, width, r, step, length, pairs, pts, x, cen, cand)
    if n_goal == 0:
        return 0, NO_GOAL_CELL, -1
    seeds = cand[:n_goal].copy()
    n_start = _linked_cells(start, free, lo, width, r, step, length, pairs, pts, x, cen, cand)
    if n_start == 0:
        return 0, NO_START_CELL, -1
    for s in range(n_start):
        entry[cand[s]] = tag
    first = wavefront(free, seeds, n_goal, entry, tag, r, value, stamp, queue, True)
    if first < 0:
        return 0, UNREACHABLE, -1
    final[:] = goal
    return descend(first, tag, r, value, stamp, path), OK, _cell(goal, lo, width, r)


@nb.njit(cache=True)
def _touch_path(start, arc, sensor, free, field, index, tag, lo, width, r, step, length, pairs,
                radius, offset, value, stamp, path, final, scratch):
    """Cell path down the sensor's pre-computed NF1 field to a touching cell, whose
    centre then gets the final adjustment toward the exact target (``adjust_touch``)."""
    pts, x, cen, cand = scratch
    n_start = _linked_cells(start, free, lo, width, r, step, length, pairs, pts, x, cen, cand)
    if n_start == 0:
        return 0, NO_START_CELL, -1
    for c in range(index.shape[0]):  # unpack this sensor's field into the tagged work arrays
        if index[c] >= 0 and field[sensor, index[c]] != 255:
            stamp[c] = tag
            value[c] = field[sensor, index[c]]
    best = -1
    for e in range(n_start):
        c = cand[e]
        if stamp[c] == tag and (best < 0 or value[c] < value[best]):
            best = c
    if best < 0:
        return 0, UNREACHABLE, -1
    n_cells = descend(best, tag, r, value, stamp, path)
    touch_cell = path[n_cells - 1]
    _centre(touch_cell, lo, width, r, final)
    adjust_touch(final, arc, sensor, free, lo, width, r, step, length, pairs, radius, offset, pts, x, cen)
    return n_cells, OK, touch_cell


@nb.njit(cache=True)
def adjust_touch(final, arc, sensor, free, lo, width, r, step, length, pairs, radius, offset, pts, x, cen):
    """Move the contact tip of a touching posture toward the exact target, in place.

    The contact arm is re-aimed (IK) at the target, ``offset`` off the surface along its
    normal, or as far toward it as stays feasible: touching the target, collision-free
    and linked to the original posture by an exactly collision-free line.
    """
    forward_point_array(final[0], final[1], final[2], final[3], length, pts)
    tip = touches_point(pts, arc, radius, x)
    if tip < 0:
        tip = touches_point(pts, sensor // 8 + (sensor % 8 + 0.5) / 8, radius, cen)
    if tip < 0:
        return
    arc_frame(pts, arc, x)
    aim_x, aim_y = x[0] + offset * x[2], x[1] + offset * x[3]
    tip_x, tip_y = pts[tip, 0], pts[tip, 1]
    joints = (0, 1) if tip == 0 else (2, 3)
    adjusted = final.copy()
    for m in range(8):  # the furthest feasible move of the tip toward the aim point
        a = 1.0 - m / 8.0
        gx, gy = tip_x + a * (aim_x - tip_x), tip_y + a * (aim_y - tip_y)
        if not arm_ik(gx if tip == 0 else length - gx, gy, length, lo, lo + width * r, cen):
            continue
        adjusted[:] = final
        adjusted[joints[0]], adjusted[joints[1]] = cen[0], cen[1]
        forward_point_array(adjusted[0], adjusted[1], adjusted[2], adjusted[3], length, pts)
        if (touches_point(pts, arc, radius, x) >= 0
                and posture_clearance(adjusted[0], adjusted[1], adjusted[2], adjusted[3], length, pairs, pts) > CONTACT_EPS
                and visible(final, adjusted, free, -1, -1, lo, width, r, step, length, pairs, pts, x, False)):
            final[:] = adjusted
            return


@nb.njit(cache=True, parallel=True)
def nearest_touch_goals(starts, arcs, cells, offsets, free, lo, width, r, step, length, pairs, radius, offset):
    """Per task, the touching cell centre of the target's sensor nearest the start (joint
    space), finally adjusted toward the exact target: the straight-line goal."""
    n = starts.shape[0]
    goals = np.empty((n, 4))
    for i in nb.prange(n):
        pts = np.empty((6, 2))
        x = np.empty(4)
        cen = np.empty(4)
        k = nearest_sensor_index(arcs[i])
        best = -1
        best_d = np.inf
        for c in cells[offsets[k]:offsets[k + 1]]:
            _centre(c, lo, width, r, cen)
            d = 0.0
            for j in range(4):
                d += (cen[j] - starts[i, j]) ** 2
            if d < best_d:
                best_d = d
                best = c
        _centre(best, lo, width, r, goals[i])
        adjust_touch(goals[i], arcs[i], k, free, lo, width, r, step, length, pairs, radius, offset, pts, x, cen)
    return goals


@nb.njit(cache=True)
def _smooth(start, P, n_pts, free, allowed_a, allowed_b, lo, width, r, eta, step, length, pairs,
            max_steps, out_q, out_p, pts, x):
    """Gradient descent in V: head for the furthest visible path point, η per step."""
    q = start.copy()
    out_q[0, :] = q
    j = 0
    t = 0
    while True:
        while j + 1 < n_pts and (
            visible(q, P[j + 1], free, allowed_a, allowed_b, lo, width, r, step, length, pairs, pts, x)
            or (j + 1 == n_pts - 1 and _same(q, P[j]))  # last cell centre → goal: linked exactly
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


@nb.njit(cache=True)
def plan_one(start, goal, arc, free, field, index, tag, lo, width, r, eta, step, length, pairs,
             radius, offset, max_steps, value, stamp, entry, queue, path, out_q, out_p):
    """Plan one movement, to a goal posture or (arc is not NaN) to a touch target.

    Returns (number of postures, status); a failed plan is the start posture alone.
    """
    scratch = (np.empty((6, 2)), np.empty(4), np.empty(4), np.empty(7**4, dtype=np.int64))
    final = np.empty(4)
    if math.isnan(arc):
        n_cells, status, goal_cell = _posture_path(start, goal, free, tag, lo, width, r, step, length,
                                                   pairs, value, stamp, entry, queue, path, final, scratch)
    else:
        sensor = nearest_sensor_index(arc)
        n_cells, status, goal_cell = _touch_path(start, arc, sensor, free, field, index, tag, lo, width, r,
                                                 step, length, pairs, radius, offset, value, stamp, path,
                                                 final, scratch)
    if status != OK:
        out_q[0, :] = start
        out_p[0, :] = start
        return 1, status
    P = np.empty((n_cells + 1, 4))
    for i in range(n_cells):
        _centre(path[i], lo, width, r, P[i])
    P[n_cells, :] = final
    return _smooth(start, P, n_cells + 1, free, _cell(start, lo, width, r), goal_cell, lo, width, r,
                   eta, step, length, pairs, max_steps, out_q, out_p, scratch[0], scratch[1])


@nb.njit(cache=True, parallel=True)
def plan_batch(starts, goals, arcs, free, field, index, lo, width, r, eta, step, length, pairs,
               radius, offset, max_steps, threads):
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
                starts[i], goals[i], arcs[i], free, field, index, i + 1, lo, width, r, eta, step,
                length, pairs, radius, offset, max_steps, value, stamp, entry, queue, path,
                out_q[i], out_p[i],
            )
    return out_q, out_p, lengths, status


@nb.njit(cache=True, parallel=True)
def touch_fields(free, touch_bits, index, n_index, r):
    """One NF1 field per sensor over the plannable cells, uint8 (255 = unreachable).

    Seeds are the cells touching the sensor (value 0), grown over free cells. Stored
    only at plannable cells (free or touching), which is what keeps all 56 fields small.
    """
    cells = free.shape[0]
    n_sensors = 56
    out = np.full((n_sensors, n_index), 255, dtype=np.uint8)
    overflow = np.zeros(n_sensors, dtype=np.int64)
    for k in nb.prange(n_sensors):
        value = np.zeros(cells, dtype=np.int32)
        stamp = np.zeros(cells, dtype=np.int32)
        queue = np.empty(cells, dtype=np.int64)
        seeds = np.empty(cells, dtype=np.int64)
        n_seeds = 0
        bit = np.uint64(1) << np.uint64(k)
        for c in range(cells):
            if touch_bits[c] & bit:
                seeds[n_seeds] = c
                n_seeds += 1
        wavefront(free, seeds, n_seeds, stamp, 1, r, value, stamp, queue, False)
        for c in range(cells):
            if stamp[c] == 1 and index[c] >= 0:
                if value[c] >= 255:
                    overflow[k] += 1
                else:
                    out[k, index[c]] = value[c]
    return out, overflow

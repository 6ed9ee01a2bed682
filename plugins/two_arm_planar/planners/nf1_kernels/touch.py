"""Self-touch targets: the per-sensor NF1 fields, the cell path down one, and the final
adjustment of the contact tip toward the exact target (DESIGN §3, §4)."""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from callosum.plugins.two_arm_planar.kernels import CONTACT_EPS, forward_point_array, posture_clearance
from callosum.plugins.two_arm_planar.planners.nf1_kernels.grid import centre
from callosum.plugins.two_arm_planar.planners.nf1_kernels.status import NO_START_CELL, OK, UNREACHABLE
from callosum.plugins.two_arm_planar.planners.nf1_kernels.visibility import joined, linked_cells
from callosum.plugins.two_arm_planar.planners.nf1_kernels.wavefront import descend, level, wavefront
from callosum.plugins.two_arm_planar.touch import (
    WORD_BITS,
    arc_frame,
    arm_ik,
    nearest_sensor_index,
    sensor_arc,
    touches_point,
)


class Touch(NamedTuple):
    """The touch data and the aim of the final adjustment, read-only in every kernel."""

    fields: np.ndarray  # (n_sensors, n_plannable) uint8 NF1 fields, 255 = unreachable (may be empty)
    # (cells,) int32: cell → column of fields, −1 if not plannable (may be empty)
    index: np.ndarray  # type: ignore[assignment]  # the field shadows tuple.index
    radius: float  # sensor radius
    offset: float  # aim this far off the surface, along its normal
    per_side: int  # sensors per side (the body's sensors_per_side): sensor k sits at sensor_arc(k, per_side)


@nb.njit(cache=True)
def touch_path(start, arc, sensor, tag, grid, geom, touch, work, final, scratch):
    """Cell path down the sensor's pre-computed NF1 field to a touching cell, whose
    centre then gets the final adjustment toward the exact target (:func:`adjust_touch`)."""
    pts, x, cen, cand = scratch
    n_start = linked_cells(start, grid, geom, pts, x, cen, cand)
    if n_start == 0:
        return 0, NO_START_CELL, -1
    field, index = touch.fields[sensor], touch.index
    best, best_value = -1, -1
    for e in range(n_start):
        c = cand[e]
        v = level(c, tag, work.value, work.stamp, field, index)
        if v >= 0 and (best < 0 or v < best_value):
            best, best_value = c, v
    if best < 0:
        return 0, UNREACHABLE, -1
    n_cells = descend(best, tag, grid.r, work.value, work.stamp, field, index, work.path)
    touch_cell = work.path[n_cells - 1]
    centre(touch_cell, grid, final)
    adjust_touch(final, arc, sensor, grid, geom, touch, pts, x, cen)
    return n_cells, OK, touch_cell


@nb.njit(cache=True)
def adjust_touch(final, arc, sensor, grid, geom, touch, pts, x, cen):
    """Move the contact tip of a touching posture toward the exact target, in place.

    The contact arm is re-aimed (IK) at the target, ``touch.offset`` off the surface
    along its normal, or as far toward it as stays feasible: touching the target,
    collision-free and linked to the original posture by an exactly collision-free line.
    """
    length, radius, offset = geom.length, touch.radius, touch.offset
    forward_point_array(final[0], final[1], final[2], final[3], length, pts)
    tip = touches_point(pts, arc, radius, x)
    if tip < 0:
        tip = touches_point(pts, sensor_arc(sensor, touch.per_side), radius, cen)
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
        if not arm_ik(gx if tip == 0 else length - gx, gy, length, grid.lo, grid.lo + grid.width * grid.r, cen):
            continue
        adjusted[:] = final
        adjusted[joints[0]], adjusted[joints[1]] = cen[0], cen[1]
        forward_point_array(adjusted[0], adjusted[1], adjusted[2], adjusted[3], length, pts)
        if (
            touches_point(pts, arc, radius, x) >= 0
            and posture_clearance(adjusted[0], adjusted[1], adjusted[2], adjusted[3], length, geom.pairs, pts)
            > CONTACT_EPS
            and joined(final, adjusted, geom, pts, x)
        ):
            final[:] = adjusted
            return


@nb.njit(cache=True, parallel=True)
def nearest_touch_goals(starts, arcs, cells, offsets, grid, geom, touch):
    """Per task, the touching cell centre of the target's sensor nearest the start (joint
    space), finally adjusted toward the exact target: the straight-line goal. ``cells``
    and ``offsets`` list each sensor's touching cells (``TouchData.sensor_cells``)."""
    n = starts.shape[0]
    goals = np.empty((n, 4))
    for i in nb.prange(n):
        pts = np.empty((6, 2))
        x = np.empty(4)
        cen = np.empty(4)
        k = nearest_sensor_index(arcs[i], touch.per_side)
        best = -1
        best_d = np.inf
        for c in cells[offsets[k] : offsets[k + 1]]:
            centre(c, grid, cen)
            d = 0.0
            for j in range(4):
                d += (cen[j] - starts[i, j]) ** 2
            if d < best_d:
                best_d = d
                best = c
        centre(best, grid, goals[i])
        adjust_touch(goals[i], arcs[i], k, grid, geom, touch, pts, x, cen)
    return goals


@nb.njit(cache=True, parallel=True)
def touch_fields(links, touch_bits, index, n_index, r, n_sensors):
    """One NF1 field per sensor over the plannable cells, uint8 (255 = unreachable).

    Seeds are the cells touching the sensor (value 0; ``touch_bits`` (cells, words), bit
    k % 64 of word k // 64), grown over free cells (``links``: :attr:`Grid.links`).
    Stored only at plannable cells (free or touching), which is what keeps all the fields
    small.
    """
    cells = links.shape[0]
    out = np.full((n_sensors, n_index), 255, dtype=np.uint8)
    overflow = np.zeros(n_sensors, dtype=np.int64)
    for k in nb.prange(n_sensors):
        value = np.zeros(cells, dtype=np.int32)
        stamp = np.zeros(cells, dtype=np.int32)
        queue = np.empty(cells, dtype=np.int64)
        place = np.empty(cells, dtype=np.int32)
        seeds = np.empty(cells, dtype=np.int64)
        n_seeds = 0
        word = k // WORD_BITS
        bit = np.uint64(1) << np.uint64(k % WORD_BITS)
        for c in range(cells):
            if touch_bits[c, word] & bit:
                seeds[n_seeds] = c
                n_seeds += 1
        wavefront(links, seeds, n_seeds, stamp, 1, r, value, stamp, queue, place, False)
        for c in range(cells):
            if stamp[c] == 1 and index[c] >= 0:
                if value[c] >= 255:
                    overflow[k] += 1
                else:
                    out[k, index[c]] = value[c]
    return out, overflow

"""Numba kernels for the two-arm planar body: kinematics, exact segment distances, clearance.

Everything here is scalar code compiled with numba and called from batch loops, so a
batch of millions of postures never touches the Python interpreter. Angles are degrees.
Points are indexed A=0, B=1, C=2, D=3, E=4, F=5 (DESIGN §1).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from callosum.api import CONTACT_EPS  # distances at or below it are an intersection

# Checked (non-adjacent) segment pairs, as point-index quadruples (p0, p1, q0, q1):
# AB–CD, AB–DE, AB–EF, BC–DE, BC–EF, CD–EF.
PAIRS = np.array(
    [[0, 1, 2, 3], [0, 1, 3, 4], [0, 1, 4, 5], [1, 2, 3, 4], [1, 2, 4, 5], [2, 3, 4, 5]],
    dtype=np.int64,
)

SAFE, NEAR, COLLIDING, OUT_OF_BOUNDS = 0, 1, 2, 3
_DEG = math.pi / 180.0
# Per checked pair (rows as in PAIRS), how far its two segments can move per radian of
# each joint θ1..θ4, in segment lengths: a forearm point lies at most 2 lengths from its
# shoulder and 1 from its elbow, an upper-arm point at most 1 from its shoulder, and the
# body segment CD never moves. A pair's distance is Lipschitz in the joint angles with
# these constants, which is what makes the continuous check certified (DESIGN §7).
LEVERS = np.array(
    [[2, 1, 0, 0], [2, 1, 1, 0], [2, 1, 2, 1], [1, 0, 1, 0], [1, 0, 2, 1], [0, 0, 2, 1]],
    dtype=np.float64,
)
# A path counts as in contact where the sweep brings a distance within this of zero (or
# of the thickness, for thick-arm contact): a billionth of a segment, far below anything
# physical, and what lets the advancement stop while approaching a contact.
SWEEP_TOL = 1e-9
SWEEP_MAX_ITER = 1_000_000


@nb.njit(cache=True, inline="always")
def forward_point_array(q0, q1, q2, q3, length, out):
    """Write the six chain points A..F of one posture into out (6, 2)."""
    a1 = q0 * _DEG
    a2 = (q0 + q1 - 180.0) * _DEG
    a3 = q2 * _DEG
    a4 = (q2 + q3 - 180.0) * _DEG
    bx = length * math.cos(a1)
    by = length * math.sin(a1)
    ex = length - length * math.cos(a3)
    ey = length * math.sin(a3)
    out[0, 0] = bx + length * math.cos(a2)
    out[0, 1] = by + length * math.sin(a2)
    out[1, 0] = bx
    out[1, 1] = by
    out[2, 0] = 0.0
    out[2, 1] = 0.0
    out[3, 0] = length
    out[3, 1] = 0.0
    out[4, 0] = ex
    out[4, 1] = ey
    out[5, 0] = ex - length * math.cos(a4)
    out[5, 1] = ey + length * math.sin(a4)


@nb.njit(cache=True, inline="always")
def _point_segment_sq(px, py, ax, ay, bx, by):
    dx = bx - ax
    dy = by - ay
    den = dx * dx + dy * dy
    t = 0.0
    if den > 0.0:
        t = ((px - ax) * dx + (py - ay) * dy) / den
        t = min(1.0, max(0.0, t))
    cx = ax + t * dx - px
    cy = ay + t * dy - py
    return cx * cx + cy * cy


@nb.njit(cache=True, inline="always")
def segment_distance(ax, ay, bx, by, cx, cy, dx, dy):
    """Exact shortest distance between segments AB and CD (0 when they cross)."""
    d1 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    d2 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
    d3 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
    d4 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
    if ((d1 > 0.0 and d2 < 0.0) or (d1 < 0.0 and d2 > 0.0)) and ((d3 > 0.0 and d4 < 0.0) or (d3 < 0.0 and d4 > 0.0)):
        return 0.0
    best = _point_segment_sq(ax, ay, cx, cy, dx, dy)
    best = min(best, _point_segment_sq(bx, by, cx, cy, dx, dy))
    best = min(best, _point_segment_sq(cx, cy, ax, ay, bx, by))
    best = min(best, _point_segment_sq(dx, dy, ax, ay, bx, by))
    return math.sqrt(best)


@nb.njit(cache=True, inline="always")
def points_clearance(pts, pairs):
    """Smallest distance over the checked pairs of one posture's points."""
    best = np.inf
    for k in range(pairs.shape[0]):
        i0, i1, j0, j1 = pairs[k, 0], pairs[k, 1], pairs[k, 2], pairs[k, 3]
        d = segment_distance(
            pts[i0, 0],
            pts[i0, 1],
            pts[i1, 0],
            pts[i1, 1],
            pts[j0, 0],
            pts[j0, 1],
            pts[j1, 0],
            pts[j1, 1],
        )
        if d < best:
            best = d
    return best


@nb.njit(cache=True, inline="always")
def posture_clearance(q0, q1, q2, q3, length, pairs, pts):
    forward_point_array(q0, q1, q2, q3, length, pts)
    return points_clearance(pts, pairs)


@nb.njit(cache=True, parallel=True)
def clearance_batch(q, length, pairs):
    """Clearance of every posture in q (n, 4)."""
    n = q.shape[0]
    out = np.empty(n)
    for i in nb.prange(n):
        pts = np.empty((6, 2))
        out[i] = posture_clearance(q[i, 0], q[i, 1], q[i, 2], q[i, 3], length, pairs, pts)
    return out


@nb.njit(cache=True, inline="always")
def classify_clearance(clearance, thickness):
    if clearance <= CONTACT_EPS:
        return COLLIDING
    if clearance < thickness:
        return NEAR
    return SAFE


@nb.njit(cache=True, parallel=True)
def grid_labels(centres, length, thickness, pairs):
    """Label every cell of the 4-D grid (safe / near / colliding) by its centre posture.

    The six checked pairs split by arm: AB–CD involves only the left arm and CD–EF
    only the right, so those are computed once per arm posture (r² work instead of r⁴);
    the four cross-arm pairs are computed per cell, skipped when the two arms' bounding
    boxes are further apart than the thickness (most of the space).
    """
    r = centres.shape[0]
    m = r * r
    left = np.empty((m, 3, 2))  # A, B, C
    right = np.empty((m, 3, 2))  # D, E, F
    left_self = np.empty(m)
    right_self = np.empty(m)
    lbox = np.empty((m, 4))
    rbox = np.empty((m, 4))
    for i in nb.prange(m):
        pts = np.empty((6, 2))
        a, b = centres[i // r], centres[i % r]
        forward_point_array(a, b, 90.0, 180.0, length, pts)
        for k in range(3):
            left[i, k, 0] = pts[k, 0]
            left[i, k, 1] = pts[k, 1]
        left_self[i] = segment_distance(
            pts[0, 0], pts[0, 1], pts[1, 0], pts[1, 1], pts[2, 0], pts[2, 1], pts[3, 0], pts[3, 1]
        )
        forward_point_array(90.0, 180.0, a, b, length, pts)
        for k in range(3):
            right[i, k, 0] = pts[k + 3, 0]
            right[i, k, 1] = pts[k + 3, 1]
        right_self[i] = segment_distance(
            pts[2, 0], pts[2, 1], pts[3, 0], pts[3, 1], pts[4, 0], pts[4, 1], pts[5, 0], pts[5, 1]
        )
        lbox[i, 0] = min(left[i, 0, 0], left[i, 1, 0], left[i, 2, 0])
        lbox[i, 1] = max(left[i, 0, 0], left[i, 1, 0], left[i, 2, 0])
        lbox[i, 2] = min(left[i, 0, 1], left[i, 1, 1], left[i, 2, 1])
        lbox[i, 3] = max(left[i, 0, 1], left[i, 1, 1], left[i, 2, 1])
        rbox[i, 0] = min(right[i, 0, 0], right[i, 1, 0], right[i, 2, 0])
        rbox[i, 1] = max(right[i, 0, 0], right[i, 1, 0], right[i, 2, 0])
        rbox[i, 2] = min(right[i, 0, 1], right[i, 1, 1], right[i, 2, 1])
        rbox[i, 3] = max(right[i, 0, 1], right[i, 1, 1], right[i, 2, 1])
    labels = np.empty((m, m), dtype=np.uint8)
    for i in nb.prange(m):
        for j in range(m):
            c = min(left_self[i], right_self[j])
            gap = max(
                lbox[i, 0] - rbox[j, 1], rbox[j, 0] - lbox[i, 1], lbox[i, 2] - rbox[j, 3], rbox[j, 2] - lbox[i, 3]
            )
            if gap < thickness and c > CONTACT_EPS:
                # cross pairs: (A,B)-(D,E), (A,B)-(E,F), (B,C)-(D,E), (B,C)-(E,F)
                for s in range(2):
                    for t in range(2):
                        d = segment_distance(
                            left[i, s, 0],
                            left[i, s, 1],
                            left[i, s + 1, 0],
                            left[i, s + 1, 1],
                            right[j, t, 0],
                            right[j, t, 1],
                            right[j, t + 1, 0],
                            right[j, t + 1, 1],
                        )
                        if d < c:
                            c = d
            labels[i, j] = classify_clearance(c, thickness)
    return labels.reshape((r, r, r, r))


@nb.njit(cache=True, inline="always")
def pair_distances(q0, q1, q2, q3, length, pairs, pts, out):
    """Distance of every checked pair of one posture, into out (n_pairs,); returns the smallest."""
    forward_point_array(q0, q1, q2, q3, length, pts)
    best = np.inf
    for k in range(pairs.shape[0]):
        i0, i1, j0, j1 = pairs[k, 0], pairs[k, 1], pairs[k, 2], pairs[k, 3]
        out[k] = segment_distance(
            pts[i0, 0],
            pts[i0, 1],
            pts[i1, 0],
            pts[i1, 1],
            pts[j0, 0],
            pts[j0, 1],
            pts[j1, 0],
            pts[j1, 1],
        )
        if out[k] < best:
            best = out[k]
    return best


@nb.njit(cache=True)
def sweep_reaches(qa, qb, da, floor, length, pairs, levers, d, x, pts):
    """Does some pair's distance fall to ``floor`` on the joint-space segment qa→qb?

    Conservative advancement (certified, no sampling): on the segment q(s) = qa + s(qb−qa),
    pair k's distance changes at most ``rate_k`` per unit s (the Lipschitz bound from
    ``levers``), so no pair can fall to the floor before s + (d_k − floor)/rate_k. The
    sweep advances by the smallest such step until it passes the end (False) or some
    distance is within SWEEP_TOL of the floor (True: the path touches or goes below it).
    ``da`` holds the pair distances at qa; the end qb itself is the caller's to check.
    Returns (reached, smallest distance evaluated).
    """
    n_pairs = pairs.shape[0]
    rates = np.empty(n_pairs)
    for k in range(n_pairs):
        rate = 0.0
        for j in range(4):
            rate += levers[k, j] * abs(qb[j] - qa[j])
        rates[k] = rate * length * _DEG
    best = np.inf
    for k in range(n_pairs):
        d[k] = da[k]
        best = min(best, da[k])
    s = 0.0
    for _ in range(SWEEP_MAX_ITER):
        m = np.inf
        ds = np.inf
        for k in range(n_pairs):
            m = min(m, d[k])
            if rates[k] > 0.0:
                ds = min(ds, (d[k] - floor) / rates[k])
        best = min(best, m)
        if m <= floor + SWEEP_TOL:
            return True, best
        s += ds
        if s >= 1.0:
            return False, best
        for j in range(4):
            x[j] = qa[j] + s * (qb[j] - qa[j])
        pair_distances(x[0], x[1], x[2], x[3], length, pairs, pts, d)
    return True, best  # never seen in practice: a distance hovering just above the floor


@nb.njit(cache=True)
def segment_clear(qa, qb, length, pairs, levers, da, db, d, x, pts):
    """Is the whole joint-space segment qa→qb free of contact (both ends included)?"""
    if pair_distances(qa[0], qa[1], qa[2], qa[3], length, pairs, pts, da) <= SWEEP_TOL:
        return False
    if pair_distances(qb[0], qb[1], qb[2], qb[3], length, pairs, pts, db) <= SWEEP_TOL:
        return False
    return not sweep_reaches(qa, qb, da, 0.0, length, pairs, levers, d, x, pts)[0]


@nb.njit(cache=True, parallel=True)
def polyline_clearance(traj, lengths, thickness, length, pairs, levers):
    """Certified continuous check of joint-space polylines (conservative advancement).

    traj (n, T, 4), lengths (n,) = number of valid postures. Per path: the smallest pair
    distance evaluated (exact at the evaluated postures, an upper bound of the true
    minimum), the index of the posture ending the first step in contact (0 = the start
    itself, -1 = never; the check stops there), and whether the clearance falls below
    ``thickness`` anywhere up to that point (certified like the contact test).
    """
    n = traj.shape[0]
    n_pairs = pairs.shape[0]
    min_c = np.empty(n)
    first_hit = np.full(n, -1, dtype=np.int64)
    thick = np.zeros(n, dtype=np.bool_)
    for i in nb.prange(n):
        pts = np.empty((6, 2))
        da = np.empty(n_pairs)
        db = np.empty(n_pairs)
        d = np.empty(n_pairs)
        x = np.empty(4)
        q = traj[i]
        best = pair_distances(q[0, 0], q[0, 1], q[0, 2], q[0, 3], length, pairs, pts, da)
        thick[i] = best < thickness
        if best <= SWEEP_TOL:
            first_hit[i] = 0
        for t in range(lengths[i] - 1):
            if first_hit[i] >= 0:
                break
            mb = pair_distances(q[t + 1, 0], q[t + 1, 1], q[t + 1, 2], q[t + 1, 3], length, pairs, pts, db)
            best = min(best, mb)
            if mb <= SWEEP_TOL:
                first_hit[i] = t + 1
            else:
                if not thick[i]:
                    if mb < thickness:
                        thick[i] = True
                    else:
                        below, m = sweep_reaches(q[t], q[t + 1], da, thickness, length, pairs, levers, d, x, pts)
                        best = min(best, m)
                        thick[i] = below
                if thick[i]:
                    hit, m = sweep_reaches(q[t], q[t + 1], da, 0.0, length, pairs, levers, d, x, pts)
                    best = min(best, m)
                    if hit:
                        first_hit[i] = t + 1
            for k in range(n_pairs):
                da[k] = db[k]
        if first_hit[i] >= 0:
            thick[i] = True
        min_c[i] = best
    return min_c, first_hit, thick

"""Numba kernels for the planar-chain bodies: n-link kinematics, clearance, grids, the
certified continuous check and the hand IK.

A chain of ``n`` links has the n + 2 points of :meth:`PlanarChain.forward`, hand tip
first: point n − 1 − k is the distal end of link k, point n the shoulder (0, 0), point
n + 1 the trunk end (L, 0). Segment i joins points i and i + 1: segment n − 1 − k is
link k, segment n the trunk. The exact segment distance, the clearance over the checked
pairs and the contact threshold are the two-arm body's (imported, not copied); what is
here is what depends on the number of joints. Angles are degrees.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from callosum.plugins.two_arm_planar.kernels import (
    CONTACT_EPS,
    SWEEP_MAX_ITER,
    SWEEP_TOL,
    classify_clearance,
    points_clearance,
    segment_distance,
)

__all__ = [
    "CONTACT_EPS",
    "chain_levers",
    "chain_pairs",
    "chain_points",
    "clearance_batch",
    "forward_batch",
    "grid_labels",
    "hand_ik",
    "pair_distances",
    "polyline_clearance",
    "sweep_reaches",
]

_DEG = math.pi / 180.0


def chain_pairs(links: int) -> np.ndarray:
    """The checked segment pairs of an ``links``-link chain with its trunk: every
    non-adjacent pair (i, j), j ≥ i + 2, as point-index quadruples (i, i+1, j, j+1)."""
    rows = [(i, i + 1, j, j + 1) for i in range(links + 1) for j in range(i + 2, links + 1)]
    return np.array(rows, dtype=np.int64).reshape(-1, 4)


def chain_levers(links: int) -> np.ndarray:
    """Per checked pair (rows of :func:`chain_pairs`) and joint, the Lipschitz lever in
    segment lengths: how far a point of the pair can move per radian of that joint,
    relative to the other segment of the pair.

    Joint k turns links k … n − 1 (segments 0 … n − 1 − k) rigidly about its pivot,
    point n − k. A joint that moves both segments of a pair, or neither, leaves their
    distance as it is (lever 0); one that moves only segment i moves its points at most
    n − k − i lengths (the chain from the pivot to the segment's far end, point i) per
    radian. Summed over the joints, that bounds the pair distance's rate along a straight
    joint-space step in the frame of the segment not moved, which is what certifies the
    continuous check.
    """
    pairs = chain_pairs(links)
    levers = np.zeros((len(pairs), links))
    for row, (i, _, j, _) in enumerate(pairs):
        for k in range(links):
            moves_i, moves_j = i <= links - 1 - k, j <= links - 1 - k
            if moves_i != moves_j:
                levers[row, k] = links - k - (i if moves_i else j)
    return levers


@nb.njit(cache=True, inline="always")
def chain_points(q, length, out):
    """Write the n + 2 points of one posture q (n,) into out (n + 2, 2), hand tip first."""
    n = q.shape[0]
    a = 0.0
    x = 0.0
    y = 0.0
    for k in range(n):
        a = q[0] if k == 0 else a + q[k] - 180.0  # link k's absolute angle
        x += length * math.cos(a * _DEG)
        y += length * math.sin(a * _DEG)
        out[n - 1 - k, 0] = x
        out[n - 1 - k, 1] = y
    out[n, 0] = 0.0
    out[n, 1] = 0.0
    out[n + 1, 0] = length
    out[n + 1, 1] = 0.0


@nb.njit(cache=True, parallel=True)
def forward_batch(q, length):
    """Points (m, n + 2, 2) of every posture in q (m, n)."""
    m, n = q.shape
    out = np.empty((m, n + 2, 2))
    for i in nb.prange(m):
        chain_points(q[i], length, out[i])
    return out


@nb.njit(cache=True, parallel=True)
def clearance_batch(q, length, pairs):
    """Clearance of every posture in q (m, n)."""
    m, n = q.shape
    out = np.empty(m)
    for i in nb.prange(m):
        pts = np.empty((n + 2, 2))
        chain_points(q[i], length, pts)
        out[i] = points_clearance(pts, pairs)
    return out


@nb.njit(cache=True, parallel=True)
def grid_labels(centres, n, length, thickness, pairs):
    """Codes (r^n,) of the dense n-D grid, row-major, each cell by its centre posture."""
    r = centres.shape[0]
    cells = r**n
    labels = np.empty(cells, dtype=np.uint8)
    for c in nb.prange(cells):
        q = np.empty(n)
        stride = 1
        for k in range(n - 1, -1, -1):
            q[k] = centres[(c // stride) % r]
            stride *= r
        pts = np.empty((n + 2, 2))
        chain_points(q, length, pts)
        labels[c] = classify_clearance(points_clearance(pts, pairs), thickness)
    return labels


@nb.njit(cache=True)
def pair_distances(q, length, pairs, pts, out):
    """Distance of every checked pair of posture q, into out (n_pairs,); returns the smallest."""
    chain_points(q, length, pts)
    best = np.inf
    for k in range(pairs.shape[0]):
        i0, i1, j0, j1 = pairs[k, 0], pairs[k, 1], pairs[k, 2], pairs[k, 3]
        out[k] = segment_distance(
            pts[i0, 0], pts[i0, 1], pts[i1, 0], pts[i1, 1], pts[j0, 0], pts[j0, 1], pts[j1, 0], pts[j1, 1]
        )
        best = min(best, out[k])
    return best


@nb.njit(cache=True)
def sweep_reaches(qa, qb, da, floor, length, pairs, levers, d, x, pts):
    """Does some pair's distance fall to ``floor`` on the joint-space segment qa→qb?

    Conservative advancement, as the two-arm body's ``sweep_reaches`` but for any number
    of joints: along q(s) = qa + s(qb − qa), pair k's distance changes at most rate_k per
    unit s (``levers`` · |qb − qa|, radians, times the length), so no pair reaches the
    floor before s + (d_k − floor)/rate_k; advance by the smallest such step until past
    the end (False) or within SWEEP_TOL of the floor (True). ``da`` holds the distances
    at qa; the end qb is the caller's to check. Returns (reached, smallest distance seen).
    """
    n_pairs, n = levers.shape
    rates = np.empty(n_pairs)
    for k in range(n_pairs):
        rate = 0.0
        for j in range(n):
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
        for j in range(n):
            x[j] = qa[j] + s * (qb[j] - qa[j])
        pair_distances(x, length, pairs, pts, d)
    return True, best  # never seen in practice: a distance hovering just above the floor


@nb.njit(cache=True, parallel=True)
def polyline_clearance(traj, lengths, thickness, length, pairs, levers):
    """Certified continuous check of joint-space polylines traj (m, T, n) with ``lengths``
    (m,) valid postures each: the smallest pair distance evaluated, the index of the
    posture ending the first step in contact (0 = the start, -1 = never; the check stops
    there) and whether the clearance falls below ``thickness`` anywhere up to there.
    The thick test runs first on each step (a sweep to the thickness floor); only a step
    that comes that close is swept down to contact."""
    m, _, n = traj.shape
    n_pairs = pairs.shape[0]
    min_c = np.empty(m)
    first_hit = np.full(m, -1, dtype=np.int64)
    thick = np.zeros(m, dtype=np.bool_)
    for i in nb.prange(m):
        pts = np.empty((n + 2, 2))
        da = np.empty(n_pairs)
        db = np.empty(n_pairs)
        d = np.empty(n_pairs)
        x = np.empty(n)
        q = traj[i]
        best = pair_distances(q[0], length, pairs, pts, da)
        thick[i] = best < thickness
        if best <= SWEEP_TOL:
            first_hit[i] = 0
        for t in range(lengths[i] - 1):
            if first_hit[i] >= 0:
                break
            mb = pair_distances(q[t + 1], length, pairs, pts, db)
            best = min(best, mb)
            if mb <= SWEEP_TOL:
                first_hit[i] = t + 1
            else:
                if not thick[i]:
                    if mb < thickness:
                        thick[i] = True
                    else:
                        below, low = sweep_reaches(q[t], q[t + 1], da, thickness, length, pairs, levers, d, x, pts)
                        best = min(best, low)
                        thick[i] = below
                if thick[i]:
                    hit, low = sweep_reaches(q[t], q[t + 1], da, 0.0, length, pairs, levers, d, x, pts)
                    best = min(best, low)
                    if hit:
                        first_hit[i] = t + 1
            for k in range(n_pairs):
                da[k] = db[k]
        if first_hit[i] >= 0:
            thick[i] = True
        min_c[i] = best
    return min_c, first_hit, thick


@nb.njit(cache=True, inline="always")
def _wrap(angle, lo):
    """``angle`` moved by whole turns into [lo, lo + 360)."""
    return lo + (angle - lo) % 360.0


@nb.njit(cache=True, inline="always")
def _two_link(x, y, length, lo, out):
    """Closed-form IK of a two-link arm from the origin to (x, y), the two-arm body's left
    arm: the elbow's interior angle by the law of cosines (in [0°, 180°]), the shoulder
    (180° − elbow)/2 beyond the bearing, wrapped into [lo, lo + 360). Writes
    (shoulder, elbow) into out[0], out[1]; returns whether (x, y) is within reach."""
    c = 1.0 - (x * x + y * y) / (2.0 * length * length)
    elbow = math.degrees(math.acos(min(1.0, max(-1.0, c))))
    out[0] = _wrap(math.degrees(math.atan2(y, x)) + (180.0 - elbow) / 2.0, lo)
    out[1] = elbow
    return abs(c) <= 1.0 + 1e-12


@nb.njit(cache=True, inline="always")
def _wrist_candidate(tx, ty, phi, length, lo, out):
    """The three-link posture with the last link at absolute angle ``phi``, into out (3,):
    the wrist at tip − L(cos φ, sin φ), the first two links by :func:`_two_link`, the last
    joint φ − a₁ + 180° wrapped into [lo, lo + 360). Returns whether the wrist is in reach."""
    reach = _two_link(tx - length * math.cos(phi * _DEG), ty - length * math.sin(phi * _DEG), length, lo, out)
    out[2] = _wrap(phi - (out[0] + out[1] - 180.0) + 180.0, lo)
    return reach


@nb.njit(cache=True, inline="always")
def _inside(q, lo, hi):
    for k in range(q.shape[0]):
        if q[k] < lo or q[k] > hi:
            return False
    return True


@nb.njit(cache=True, parallel=True)
def hand_ik(tips, n, length, lo, hi, pairs, candidates):
    """Postures (m, n) putting the hand tip on tips (m, 2), and their validity (m,).

    n = 2: the closed form. n = 3: the last link's absolute angle φ takes ``candidates``
    evenly spaced values from 0°, then the equal-bends value (every interior angle
    180° − δ, tip distance L(1 + 2 cos δ), so φ = bearing − δ: the middle of the valid φ
    of a target near full reach, narrower there than the grid's step); each candidate is
    :func:`_wrist_candidate`, valid when the wrist is in reach and every joint inside
    [lo, hi]; the valid one of largest clearance wins (the first in that order on a tie);
    with none valid, the equal-bends one (δ = 0 beyond reach: stretched toward the target).
    """
    m = tips.shape[0]
    q = np.empty((m, n))
    valid = np.zeros(m, dtype=np.bool_)
    for i in nb.prange(m):
        tx, ty = tips[i, 0], tips[i, 1]
        if n == 2:
            reach = _two_link(tx, ty, length, lo, q[i])
            valid[i] = reach and _inside(q[i], lo, hi)
            continue
        cand = np.empty(n)
        pts = np.empty((n + 2, 2))
        best = -1.0
        reach = math.sqrt(tx * tx + ty * ty) / length
        curl = math.degrees(math.atan2(ty, tx)) - math.degrees(math.acos(min(1.0, max(-1.0, (reach - 1.0) / 2.0))))
        for c in range(candidates + 1):
            phi = c * 360.0 / candidates if c < candidates else curl
            if not _wrist_candidate(tx, ty, phi, length, lo, cand) or not _inside(cand, lo, hi):
                continue
            chain_points(cand, length, pts)
            clear = points_clearance(pts, pairs)
            if clear > best:
                best = clear
                valid[i] = True
                q[i, :] = cand
        if not valid[i]:
            _wrist_candidate(tx, ty, curl, length, lo, q[i])
    return q, valid

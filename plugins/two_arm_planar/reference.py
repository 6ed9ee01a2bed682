"""Plain-numpy reference versions of the body geometry and the NF1 planner (no numba).

Why this exists: it is written independently from DESIGN §1–§4, not from the numba
kernels, so the tests can use it as an oracle for ``kernels.py`` / ``planners/nf1_kernels/``,
and the benchmarks under ``bench/`` use it as the baseline the numba code is measured
against. It favours clarity over speed; nothing in the library imports it.

Angles are degrees, segment length ``length`` (default 1). Points are A..F (DESIGN §1).
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np

# Non-adjacent segment pairs as point indices (p0, p1, q0, q1), DESIGN §1:
# AB–CD, AB–DE, AB–EF, BC–DE, BC–EF, CD–EF.
CHECKED_PAIRS = np.array([[0, 1, 2, 3], [0, 1, 3, 4], [0, 1, 4, 5], [1, 2, 3, 4], [1, 2, 4, 5], [2, 3, 4, 5]])
CONTACT_EPS = 1e-12  # clearance at or below this counts as an intersection
SWEEP_TOL = 1e-9  # a path within this of contact counts as in contact
# Joint lever arms (segment lengths per radian of θ1..θ4) of each checked pair's two segments.
SWEEP_LEVERS = np.array([[2, 1, 0, 0], [2, 1, 1, 0], [2, 1, 2, 1], [1, 0, 1, 0], [1, 0, 2, 1], [0, 0, 2, 1]], float)
SAFE, NEAR, COLLIDING = 0, 1, 2
OK, NO_GOAL_CELL, NO_START_CELL, UNREACHABLE, STUCK, BUDGET = 0, 1, 2, 3, 4, 5


# --------------------------------------------------------------------------- geometry


def forward(q: np.ndarray, length: float = 1.0) -> np.ndarray:
    """Chain points A..F, shape (..., 6, 2), of postures (..., 4), straight from DESIGN §1."""
    q = np.asarray(q, dtype=float)
    t1, t2, t3, t4 = (np.deg2rad(q[..., k]) for k in range(4))
    fore_l = t1 + t2 - math.pi  # direction of B→A
    fore_r = t3 + t4 - math.pi  # mirrored direction of E→F
    pts = np.zeros(q.shape[:-1] + (6, 2))
    pts[..., 1, 0] = length * np.cos(t1)  # B
    pts[..., 1, 1] = length * np.sin(t1)
    pts[..., 0, 0] = pts[..., 1, 0] + length * np.cos(fore_l)  # A
    pts[..., 0, 1] = pts[..., 1, 1] + length * np.sin(fore_l)
    pts[..., 3, 0] = length  # D (C stays at the origin)
    pts[..., 4, 0] = length - length * np.cos(t3)  # E
    pts[..., 4, 1] = length * np.sin(t3)
    pts[..., 5, 0] = pts[..., 4, 0] - length * np.cos(fore_r)  # F
    pts[..., 5, 1] = pts[..., 4, 1] + length * np.sin(fore_r)
    return pts


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z of (a − o) × (b − o): its sign says on which side of line o→a point b lies."""
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])


def _point_segment_sq(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distance from points p to segments ab (degenerate segments allowed)."""
    ab = b - a
    den = np.einsum("...i,...i->...", ab, ab)
    num = np.einsum("...i,...i->...", p - a, ab)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(den > 0, np.clip(num / np.where(den > 0, den, 1.0), 0.0, 1.0), 0.0)
    diff = a + t[..., None] * ab - p
    return np.einsum("...i,...i->...", diff, diff)


def segment_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Exact shortest distance between segments ab and cd, points (..., 2) → (...).

    A proper crossing (each segment strictly straddles the other's line) gives 0.
    Every other case — disjoint, touching, or collinear and overlapping — has its
    minimum at an endpoint of one of the segments, so the smallest of the four
    point-to-segment distances is exact (and 0 for an overlap).
    """
    a, b, c, d = (np.asarray(x, dtype=float) for x in (a, b, c, d))
    d1, d2 = _cross(a, b, c), _cross(a, b, d)
    d3, d4 = _cross(c, d, a), _cross(c, d, b)
    crossing = (((d1 > 0) & (d2 < 0)) | ((d1 < 0) & (d2 > 0))) & (((d3 > 0) & (d4 < 0)) | ((d3 < 0) & (d4 > 0)))
    best = np.minimum(
        np.minimum(_point_segment_sq(a, c, d), _point_segment_sq(b, c, d)),
        np.minimum(_point_segment_sq(c, a, b), _point_segment_sq(d, a, b)),
    )
    return np.where(crossing, 0.0, np.sqrt(best))


def pair_distances(q: np.ndarray, length: float = 1.0) -> np.ndarray:
    """Distance of each of the six checked pairs of postures (..., 4) → (..., 6)."""
    pts = forward(q, length)
    p = CHECKED_PAIRS
    return segment_distance(pts[..., p[:, 0], :], pts[..., p[:, 1], :], pts[..., p[:, 2], :], pts[..., p[:, 3], :])


def clearance(q: np.ndarray, length: float = 1.0) -> np.ndarray:
    """Smallest distance over the six checked pairs of postures (..., 4) → (...)."""
    return pair_distances(q, length).min(axis=-1)


def segment_clear(qa: np.ndarray, qb: np.ndarray, length: float = 1.0) -> bool:
    """Is the straight joint-space segment qa→qb free of contact? Conservative advancement:
    a forearm point moves at most (2|Δθ_shoulder| + |Δθ_elbow|)·length per radian of the
    step, an upper-arm point |Δθ_shoulder|·length, so pair k's distance cannot reach 0
    before s + d_k / rate_k; advance by the smallest such step until past the end."""
    qa, qb = np.asarray(qa, dtype=float), np.asarray(qb, dtype=float)
    if min(clearance(qa, length), clearance(qb, length)) <= SWEEP_TOL:
        return False
    rates = length * np.deg2rad(SWEEP_LEVERS @ np.abs(qb - qa))
    moving = rates > 0
    s, d = 0.0, pair_distances(qa, length)
    while d.min() > SWEEP_TOL:
        s += float(np.min(d[moving] / rates[moving])) if moving.any() else math.inf
        if s >= 1.0:
            return True
        d = pair_distances(qa + s * (qb - qa), length)
    return False


def classify_clearance(c: np.ndarray, thickness: float) -> np.ndarray:
    """0 safe, 1 near (below ``thickness``), 2 colliding (clearance ≤ CONTACT_EPS)."""
    return np.where(c <= CONTACT_EPS, COLLIDING, np.where(c < thickness, NEAR, SAFE)).astype(np.uint8)


def grid_labels(centres: np.ndarray, length: float = 1.0, thickness: float = 1 / 6, chunk: int = 1 << 16) -> np.ndarray:
    """Label every cell of the r⁴ grid by its centre posture → (r, r, r, r) uint8.

    Brute force on purpose (all six pairs for every cell): it is the baseline. Cells are
    processed ``chunk`` at a time so 1 M cells × 6 pairs never sit in memory at once.
    """
    centres = np.asarray(centres, dtype=float)
    r = len(centres)
    n = r**4
    out = np.empty(n, dtype=np.uint8)
    for lo in range(0, n, chunk):
        idx = np.arange(lo, min(lo + chunk, n))
        q = centres[np.stack(np.unravel_index(idx, (r,) * 4), axis=-1)]
        out[lo : lo + len(idx)] = classify_clearance(clearance(q, length), thickness)
    return out.reshape((r,) * 4)


# --------------------------------------------------------------------------- NF1 planner


def wavefront(free: np.ndarray, seeds: np.ndarray, stop_at: np.ndarray | None = None) -> np.ndarray:
    """NF1 breadth-first values over free cells (8 face neighbours), value 0 at the seeds.

    ``free`` (r, r, r, r) bool, ``seeds`` flat cell indices (labelled 0 even if not free,
    as in the numba kernel). The whole frontier advances one level per iteration by
    shifting its mask ±1 along each axis. With ``stop_at`` (a bool mask) it stops after
    the first level that reaches a masked cell. Returns int32 values, -1 = unlabelled.
    """
    free = np.asarray(free, dtype=bool)
    value = np.full(free.shape, -1, dtype=np.int32)
    frontier = np.zeros(free.shape, dtype=bool)
    frontier.flat[np.asarray(seeds, dtype=np.int64)] = True
    value[frontier] = 0
    grown = np.empty_like(frontier)
    level = 0
    while frontier.any():
        if stop_at is not None and (frontier & stop_at).any():
            break
        grown[...] = False
        for k in range(free.ndim):
            fwd = [slice(None)] * free.ndim
            back = [slice(None)] * free.ndim
            fwd[k], back[k] = slice(1, None), slice(None, -1)
            grown[tuple(fwd)] |= frontier[tuple(back)]
            grown[tuple(back)] |= frontier[tuple(fwd)]
        grown &= free
        grown &= value < 0
        level += 1
        value[grown] = level
        frontier, grown = grown, frontier
    return value


def _cells(x: np.ndarray, lo: float, width: float, r: int) -> np.ndarray:
    """Flat cell index of postures (..., 4), clipped to the grid."""
    idx = np.clip(np.floor((x - lo) / width).astype(np.int64), 0, r - 1)
    return cast(np.ndarray, np.ravel_multi_index(np.moveaxis(idx, -1, 0), (r,) * 4))  # numpy: intp for array input


def _centres(cells: np.ndarray, lo: float, width: float, r: int) -> np.ndarray:
    return lo + width * (np.stack(np.unravel_index(cells, (r,) * 4), axis=-1) + 0.5)


def _samples(q: np.ndarray, p: np.ndarray, step: float) -> np.ndarray:
    """Points q + f (p − q), f = s/n, s = 1..n, spaced ≤ ``step`` in max-norm."""
    n = max(1, math.ceil(float(np.max(np.abs(p - q))) / step - 1e-9))
    f = np.arange(1, n + 1)[:, None] / n
    return q + f * (p - q)


def visible(
    q: np.ndarray,
    p: np.ndarray,
    free_flat: np.ndarray,
    allowed: tuple[int, ...],
    lo: float,
    width: float,
    r: int,
    step: float,
    length: float,
    grid: bool = True,
) -> bool:
    """Is the segment q→p in the safe set? (same rule as ``nf1_kernels.visible``; ``grid=False``: ``joined``)."""
    if grid:
        c = _cells(_samples(q, p, step), lo, width, r)
        if not np.all(free_flat[c] | np.isin(c, allowed)):
            return False
    return segment_clear(q, p, length)


def _linked_cells(
    q: np.ndarray, free_flat: np.ndarray, lo: float, width: float, r: int, step: float, length: float
) -> np.ndarray:
    """Free cells in q's (2ρ+1)⁴ neighbourhood (ρ = 1, 2, 3; first ρ with any) whose
    centre q reaches by an exactly collision-free straight line."""
    base = np.clip(np.floor((q - lo) / width).astype(np.int64), 0, r - 1)
    for rho in range(1, 4):
        span = np.arange(-rho, rho + 1)
        off = np.stack(np.meshgrid(span, span, span, span, indexing="ij"), -1).reshape(-1, 4)
        idx = base + off
        idx = idx[np.all((idx >= 0) & (idx < r), axis=1)]
        cells = np.ravel_multi_index(idx.T, (r,) * 4)
        cells = cells[free_flat[cells]]
        ok = [
            visible(q, cen, free_flat, (), lo, width, r, step, length, grid=False)
            for cen in _centres(cells, lo, width, r)
        ]
        if any(ok):
            return cells[np.array(ok)]
    return np.empty(0, dtype=np.int64)


def _descend(start_cell: int, value_flat: np.ndarray, r: int) -> list[int]:
    """Cells from start_cell down to value 0, trying joints 0..3, − before +."""
    stride = (r**3, r**2, r, 1)
    path = [start_cell]
    c = start_cell
    while value_flat[c] > 0:
        v = value_flat[c] - 1
        for k in range(4):
            i = (c // stride[k]) % r
            nxt = [c - stride[k]] if i > 0 else []
            nxt += [c + stride[k]] if i < r - 1 else []
            hit = [n for n in nxt if value_flat[n] == v]
            if hit:
                c = hit[0]
                break
        path.append(c)
    return path


def plan_one(
    start: np.ndarray,
    goal: np.ndarray,
    free: np.ndarray,
    lo: float,
    width: float,
    eta: float = 1.0,
    step: float = 0.25,
    length: float = 1.0,
    max_steps: int = 2000,
) -> tuple[np.ndarray, np.ndarray, int]:
    """One NF1 posture-to-posture plan in numpy/Python: the timing baseline of
    ``nf1_kernels.plan_one`` (same seeds, BFS, descent order, visibility and smoothing).

    Among equally near entry cells the lowest flat index is taken (the kernel takes the
    first in queue order), so paths may differ from the kernel's in ties.
    Returns (postures (T, 4), heading points (T, 4), status code).
    """
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    r = free.shape[0]
    free_flat = np.asarray(free, dtype=bool).ravel()
    fail = (start[None].copy(), start[None].copy())
    seeds = _linked_cells(goal, free_flat, lo, width, r, step, length)
    if len(seeds) == 0:
        return (*fail, NO_GOAL_CELL)
    entries = _linked_cells(start, free_flat, lo, width, r, step, length)
    if len(entries) == 0:
        return (*fail, NO_START_CELL)
    entry_mask = np.zeros(free.shape, dtype=bool)
    entry_mask.flat[entries] = True
    value = wavefront(free, seeds, stop_at=entry_mask).ravel()
    reached = entries[value[entries] >= 0]
    if len(reached) == 0:
        return (*fail, UNREACHABLE)
    first = int(reached[np.lexsort((reached, value[reached]))[0]])
    P = np.vstack([_centres(np.array(_descend(first, value, r)), lo, width, r), goal])
    allowed = (int(_cells(start, lo, width, r)), int(_cells(goal, lo, width, r)))
    q, j, qs, ps = start.copy(), 0, [start.copy()], []
    while True:
        while j + 1 < len(P) and (
            visible(q, P[j + 1], free_flat, allowed, lo, width, r, step, length)
            or (j + 1 == len(P) - 1 and np.array_equal(q, P[j]))  # seed centre → goal
        ):
            j += 1
        dist = float(np.linalg.norm(P[j] - q))
        ps.append(P[j].copy())
        if dist == 0.0:
            return np.array(qs), np.array(ps), OK if j == len(P) - 1 else STUCK
        if len(qs) > max_steps:
            return np.array(qs), np.array(ps), BUDGET
        q = P[j].copy() if dist <= eta else q + eta * (P[j] - q) / dist
        qs.append(q.copy())

"""Lines of sight in joint space: grid samples, certified by the body's exact geometry."""

from __future__ import annotations

import math
from typing import NamedTuple, TYPE_CHECKING

import numba as nb
import numpy as np

from callosum.plugins.two_arm_planar.kernels import LEVERS, PAIRS, segment_clear
from callosum.plugins.two_arm_planar.planners.nf1_kernels.grid import cell, centre

if TYPE_CHECKING:
    from callosum.framework.contracts import Body


class Geometry(NamedTuple):
    """The two-arm body's collision geometry, read-only in every kernel."""

    length: float  # segment length
    pairs: np.ndarray  # (n_pairs, 4) checked segment pairs (``kernels.PAIRS``)


def geometry_of(body: Body) -> Geometry:
    """The kernels' :class:`Geometry` of a two-arm-planar body."""
    return Geometry(body.length, PAIRS)


@nb.njit(cache=True)
def joined(q, p, geom, pts, x):
    """Exact: is the joint-space segment q→p free of contact? (``segment_clear``:
    conservative advancement, nothing between samples missed). It joins the start and
    goal postures, which may sit in non-free cells, to the grid."""
    n_pairs = geom.pairs.shape[0]
    return segment_clear(
        q, p, geom.length, geom.pairs, LEVERS, np.empty(n_pairs), np.empty(n_pairs), np.empty(n_pairs), x, pts
    )


@nb.njit(cache=True)
def visible(q, p, grid, step, allowed_a, allowed_b, geom, pts, x):
    """Is the joint-space segment q→p inside the safe set?

    Its cells are sampled every ≤ ``step`` degrees (max-norm): each sample must lie in a
    free cell (or in one of the two ``allowed`` cells, the start's and goal's own). The
    exact geometry is then certified along the whole segment (:func:`joined`).
    """
    span = 0.0
    for k in range(4):
        span = max(span, abs(p[k] - q[k]))
    n = max(1, int(math.ceil(span / step - 1e-9)))
    for s in range(1, n + 1):
        f = s / n
        for k in range(4):
            x[k] = q[k] + f * (p[k] - q[k])
        c = cell(x, grid)
        if grid.free[c] == 0 and c != allowed_a and c != allowed_b:
            return False
    return joined(q, p, geom, pts, x)


@nb.njit(cache=True)
def near_cells(q, rho, grid, out):
    """The free cells at max-norm distance ρ from q's cell (ρ = 1: all of its 3⁴ cube)
    into ``out``, joint 0's offset varying fastest; returns their number."""
    lo, width, r, free = grid.lo, grid.width, grid.r, grid.free
    base = np.empty(4, dtype=np.int64)
    for k in range(4):
        base[k] = min(max(int(math.floor((q[k] - lo) / width)), 0), r - 1)
    side = 2 * rho + 1
    n = 0
    for d in range(side**4):
        dd = d
        c = 0
        inside = True
        far = 0
        for k in range(4):
            offset = (dd % side) - rho
            i = base[k] + offset
            dd //= side
            far = max(far, abs(offset))
            if i < 0 or i >= r:
                inside = False
            c = c * r + i
        if inside and free[c] != 0 and (rho == 1 or far == rho):
            out[n] = c
            n += 1
    return n


@nb.njit(cache=True)
def linked_cells(q, grid, geom, pts, x, cen, out):
    """Free cells near q whose centre q reaches by an exactly collision-free straight line.

    Searches q's cells at distance ρ = 1, 2, 3 (:func:`near_cells`) and stops at the first
    ρ that yields any: a safe posture in a narrow pocket of near cells still gets onto the
    grid.
    """
    for rho in range(1, 4):
        n = 0
        for s in range(near_cells(q, rho, grid, out)):
            if linked(q, out[s], grid, geom, pts, x, cen):
                out[n] = out[s]
                n += 1
        if n > 0:
            return n
    return 0


@nb.njit(cache=True)
def linking_shell(q, grid, geom, pts, x, cen, out):
    """The cells of :func:`linked_cells`' shell around q, not yet checked: the free cells
    of the first ρ at which q reaches any cell's centre, into ``out``; returns their number
    (0: q reaches none). Checks only until the first cell q reaches, so a plan certifies a
    line to its start's cells one by one as the wavefront meets them (:func:`linked`)."""
    for rho in range(1, 4):
        n = near_cells(q, rho, grid, out)
        for s in range(n):
            if linked(q, out[s], grid, geom, pts, x, cen):
                return n
    return 0


@nb.njit(cache=True, inline="always")
def linked(q, c, grid, geom, pts, x, cen):
    """Does q reach cell c's centre by an exactly collision-free straight line?"""
    centre(c, grid, cen)
    return joined(q, cen, geom, pts, x)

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
def linked_cells(q, grid, geom, pts, x, cen, out):
    """Free cells near q whose centre q reaches by an exactly collision-free straight line.

    Searches q's (2ρ+1)⁴ neighbourhood for ρ = 1, 2, 3 and stops at the first ρ that
    yields any: a safe posture in a narrow pocket of near cells still gets onto the grid.
    """
    lo, width, r, free = grid.lo, grid.width, grid.r, grid.free
    base = np.empty(4, dtype=np.int64)
    for k in range(4):
        base[k] = min(max(int(math.floor((q[k] - lo) / width)), 0), r - 1)
    n = 0
    for rho in range(1, 4):
        side = 2 * rho + 1
        for d in range(side**4):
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
            centre(c, grid, cen)
            if joined(q, cen, geom, pts, x):
                out[n] = c
                n += 1
        if n > 0:
            return n
    return 0

"""The configuration-space grid the NF1 kernels walk, and its cell arithmetic.

Cells are flat indices into the r⁴ grid of the two-arm body's four joints,
``((i0·r + i1)·r + i2)·r + i3``; cell i along a joint spans ``[lo + i·width, lo + (i+1)·width)``.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numba as nb
import numpy as np


class Grid(NamedTuple):
    """The safe-cell map, read-only in every kernel (a numba named tuple)."""

    free: np.ndarray  # (r**4,) uint8: 1 = free (safe) cell
    lo: float  # lower joint limit, degrees
    width: float  # cell width, degrees
    r: int  # cells per joint


def grid_of(cmap: Any) -> Grid:
    """The kernels' :class:`Grid` of a ``ConfigSpaceMap``."""
    return Grid(np.ascontiguousarray(cmap.free.ravel().astype(np.uint8)), cmap.lo, cmap.width, cmap.resolution)


@nb.njit(cache=True, inline="always")
def cell(x, grid):
    """The cell holding posture x (clipped to the grid)."""
    c = 0
    for k in range(4):
        i = int(math.floor((x[k] - grid.lo) / grid.width))
        i = min(max(i, 0), grid.r - 1)
        c = c * grid.r + i
    return c


@nb.njit(cache=True, inline="always")
def centre(c, grid, out):
    """The centre posture of cell c, into ``out`` (4,)."""
    r = grid.r
    for k in range(3, -1, -1):
        out[k] = grid.lo + grid.width * ((c % r) + 0.5)
        c //= r

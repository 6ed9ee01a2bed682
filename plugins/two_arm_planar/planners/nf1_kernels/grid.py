"""The configuration-space grid the NF1 kernels walk, and its cell arithmetic.

Cells are flat indices into the r⁴ grid of the two-arm body's four joints,
``((i0·r + i1)·r + i2)·r + i3``; cell i along a joint spans ``[lo + i·width, lo + (i+1)·width)``.
Each cell's free face neighbours are kept as one byte (:func:`links_of`), so the
wavefront, a plan's inner cost, neither divides a cell index into its coordinates nor
reads the map.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any, NamedTuple

import numba as nb
import numpy as np


class Grid(NamedTuple):
    """The safe-cell map, read-only in every kernel (a numba named tuple)."""

    free: np.ndarray  # (r**4,) uint8: 1 = free (safe) cell
    links: np.ndarray  # (r**4,) uint8: bit 2k (2k + 1) = the neighbour one cell down (up) joint k is free
    lo: float  # lower joint limit, degrees
    width: float  # cell width, degrees
    r: int  # cells per joint


def grid_of(cmap: Any) -> Grid:
    """The kernels' :class:`Grid` of a ``ConfigSpaceMap``."""
    free = np.ascontiguousarray(cmap.free.ravel(), dtype=np.uint8)
    return Grid(free, _links(free.tobytes(), cmap.resolution), cmap.lo, cmap.width, cmap.resolution)


@lru_cache(maxsize=4)
def _links(free: bytes, r: int) -> np.ndarray:
    """:func:`links_of` a map, made once per map and process: a planner builds its grid
    on every call (a relabelling round makes dozens), the map read afresh each time.
    Shared by every grid of that map; no kernel writes it."""
    return links_of(np.frombuffer(free, dtype=np.uint8), r)


def sliced(grid: Grid, fixed: np.ndarray) -> Grid:
    """``grid`` restricted to the cells whose joint k sits in cell ``fixed[k]``, for
    every k with ``fixed[k] >= 0`` (a slice of the map: its other cells not free)."""
    r = grid.r
    window = tuple(slice(int(c), int(c) + 1) if c >= 0 else slice(None) for c in fixed)
    keep = sum(3 << (2 * k) for k, c in enumerate(fixed) if c < 0)  # moves along the slice's own joints
    free, links = np.zeros((r,) * 4, dtype=np.uint8), np.zeros((r,) * 4, dtype=np.uint8)
    free[window] = grid.free.reshape((r,) * 4)[window]
    links[window] = grid.links.reshape((r,) * 4)[window] & np.uint8(keep)
    return Grid(free.ravel(), links.ravel(), grid.lo, grid.width, r)


@nb.njit(cache=True)
def links_of(free, r):
    """Per cell, which of its 8 face neighbours are free cells of the grid: bit 2k for
    the neighbour one cell down joint k, bit 2k + 1 for the one up (the wavefront's order)."""
    links = np.zeros(free.shape[0], dtype=np.uint8)
    stride = (r * r * r, r * r, r, 1)
    for i0 in range(r):
        for i1 in range(r):
            for i2 in range(r):
                for i3 in range(r):
                    c = ((i0 * r + i1) * r + i2) * r + i3
                    idx = (i0, i1, i2, i3)
                    m = 0
                    for k in range(4):
                        if idx[k] > 0 and free[c - stride[k]] != 0:
                            m |= 1 << (2 * k)
                        if idx[k] < r - 1 and free[c + stride[k]] != 0:
                            m |= 1 << (2 * k + 1)
                    links[c] = m
    return links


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

"""Smoothing the cell path into η-steps: gradient descent toward the furthest visible path point."""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb

from callosum.plugins.two_arm_planar.planners.nf1_kernels.status import BUDGET, OK, STUCK
from callosum.plugins.two_arm_planar.planners.nf1_kernels.visibility import visible


class Steps(NamedTuple):
    """How the path is walked (the planner's config)."""

    eta: float  # step length, degrees (Euclidean in joint space)
    step: float  # spacing of the free-cell samples along a line of sight, degrees
    max_steps: int  # step budget per trajectory


@nb.njit(cache=True, inline="always")
def _same(a, b):
    return a[0] == b[0] and a[1] == b[1] and a[2] == b[2] and a[3] == b[3]


@nb.njit(cache=True)
def smooth(start, P, n_pts, grid, geom, steps, allowed_a, allowed_b, out_q, out_p, pts, x):
    """Gradient descent in V: head for the furthest visible path point, η per step.

    ``P[:n_pts]`` are the path points (cell centres, then the exact goal); ``allowed_a``
    and ``allowed_b`` are the start's and goal's own cells, which lines of sight may
    cross. Writes postures and targets to ``out_q``/``out_p``; returns (postures, status).
    """
    eta = steps.eta
    q = start.copy()
    out_q[0, :] = q
    j = 0
    t = 0
    while True:
        while j + 1 < n_pts and (
            visible(q, P[j + 1], grid, steps.step, allowed_a, allowed_b, geom, pts, x)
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
        if t >= steps.max_steps:
            return t + 1, BUDGET
        if dist <= eta:
            q[:] = P[j]
        else:
            for k in range(4):
                q[k] += eta * (P[j, k] - q[k]) / dist
        t += 1
        out_q[t, :] = q

"""The members of the Body contract that follow from the others, for bodies whose joint
limits are one box and whose contact is decided by ``clearance`` (every built-in body):
a body class inherits them from :class:`BoxBody` and writes only its geometry."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from callosum.framework.contracts import COLLIDING, NEAR, OUT_OF_BOUNDS, SAFE, Array

CONTACT_EPS = 1e-12
"""A clearance at or below this is contact: it absorbs round-off in touching and
collinear-overlap cases (the two-arm body's calibration posture (100, 80, 100, 80))."""


class BoxBody(ABC):
    """``in_bounds``, ``classify``, ``segment_clear`` and ``cell_centres`` from the body's
    ``joint_limits``, ``thickness``, ``clearance`` and ``polyline_check``."""

    joint_limits: tuple[float, float]
    thickness: float

    @abstractmethod
    def clearance(self, q: Array) -> Array:
        """Smallest distance (...,) between checked segment pairs; 0 when intersecting."""

    @abstractmethod
    def polyline_check(self, traj: Array, lengths: Array) -> tuple[Array, Array, Array]:
        """The certified continuous check (see :class:`~callosum.framework.contracts.Body`)."""

    def in_bounds(self, q: Array) -> Array:
        """Bool (...,): every joint inside the limits."""
        lo, hi = self.joint_limits
        q = np.asarray(q, dtype=float)
        return np.all((q >= lo) & (q <= hi), axis=-1)

    def classify(self, q: Array) -> Array:
        """Codes SAFE / NEAR / COLLIDING / OUT_OF_BOUNDS (...,) uint8."""
        q = np.asarray(q, dtype=float)
        c = self.clearance(q)
        codes = np.where(c <= CONTACT_EPS, COLLIDING, np.where(c < self.thickness, NEAR, SAFE))
        return np.where(self.in_bounds(q), codes, OUT_OF_BOUNDS).astype(np.uint8)

    def segment_clear(self, qa: Array, qb: Array) -> Array:
        """Certified: is each straight joint-space segment qa→qb (n, n_joints) free of contact?"""
        qa, qb = np.atleast_2d(qa).astype(float), np.atleast_2d(qb).astype(float)
        traj = np.ascontiguousarray(np.stack([qa, qb], axis=1))
        return self.polyline_check(traj, np.full(len(qa), 2))[1] < 0

    def cell_centres(self, resolution: int) -> Array:
        """Centres (resolution,) of the grid cells along one joint."""
        lo, hi = self.joint_limits
        width = (hi - lo) / resolution
        return lo + width * (np.arange(resolution) + 0.5)

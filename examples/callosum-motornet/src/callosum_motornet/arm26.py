"""Body ``motornet-arm26``: one MotorNet arm26 (2 joints, 6 muscles), shoulder at the origin.

A two-link chain has no pair of segments that is not joined at the elbow, and MotorNet's
elbow limit (155°) keeps the forearm off the upper arm, so nothing can collide: the
clearance is +inf, every in-bounds posture is safe and every path is clear.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from callosum.api import ComponentConfig
from callosum_motornet.arms import MuscleArms


class Arm26Config(ComponentConfig):
    timestep: float = Field(0.01, gt=0, description="MotorNet's integration step, s (one network step)")
    damping: float = Field(0.0, ge=0, description="joint damping (MotorNet's Effector damping)")
    thickness: float = Field(0.04, gt=0, description="declared segment thickness, m (the near distance)")


class Arm26(MuscleArms):
    """MotorNet's ``RigidTendonArm26`` with ``RigidTendonHillMuscle`` (see :mod:`callosum_motornet.arms`)."""

    def clearance(self, q: np.ndarray) -> np.ndarray:
        return np.full(np.asarray(q).shape[:-1], np.inf)

    def polyline_check(self, traj: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(traj)
        return np.full(n, np.inf), np.full(n, -1, dtype=np.int64), np.zeros(n, dtype=bool)

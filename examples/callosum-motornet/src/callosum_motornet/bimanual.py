"""Body ``motornet-bimanual-arm26``: two MotorNet arm26 arms mirrored about the midline.

The ``left`` arm's shoulder is at (−s/2, 0), the ``right`` arm's at (+s/2, 0), s =
``shoulder_separation``; each arm is MotorNet's arm26 with its own six muscles, the left
one mirrored (x → −x), so that shoulder 0° points each arm outward, 90° forward (+y) and
elbow flexion brings each hand toward the midline, where the hands' workspaces overlap
(they do for any s below twice the reach, l1 + l2 = 0.642 m). Postures are (left
shoulder, left elbow, right shoulder, right elbow), degrees; the network's 12 outputs
are the left arm's six excitations, then the right arm's.

Collisions: the four pairs of one left and one right segment (upper arm and forearm
each), as line segments at MotorNet's link lengths; clearance is the smallest distance
between them (0 when they cross) and a posture closer than the declared ``thickness``
is near. The continuous check of joint-space paths is certified as callosum's built-in
bodies' is, by conservative advancement: along a straight step q(s) = qa + s (qb − qa),
a segment pair's distance changes at most rate = Σ_j lever_j |qb_j − qa_j| per unit s
(a point of an upper arm moves at most l1 per radian of its shoulder; of a forearm at
most l1 + l2 per radian of its shoulder and l2 per radian of its elbow), so the step
advances by the smallest (d − floor) / rate until it passes the end (clear) or a
distance comes within ``SWEEP_TOL`` of the floor (contact, or thick contact for the
floor ``thickness``). No sampling can miss a touch.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from callosum.api import CONTACT_EPS
from callosum_motornet.arm26 import Arm26Config
from callosum_motornet.arms import MuscleArms

SWEEP_TOL = 1e-9  # metres: far below anything physical (the built-in bodies' tolerance, in their units)
SWEEP_MAX_ITER = 100_000
# the checked pairs: (left segment, right segment), segments as point indices of forward()
PAIRS = ((0, 1, 3, 4), (0, 1, 4, 5), (1, 2, 3, 4), (1, 2, 4, 5))


class BimanualConfig(Arm26Config):
    shoulder_separation: float = Field(0.3, gt=0, description="distance between the two shoulders, m")


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab, ap = b - a, p - a
    t = np.clip(np.sum(ap * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab, axis=-1)


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])


def segment_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Exact distance (...,) between segments a–b and c–d (..., 2): 0 where they cross."""
    d1, d2, d3, d4 = _cross(c, d, a), _cross(c, d, b), _cross(a, b, c), _cross(a, b, d)
    crossing = (d1 * d2 < 0) & (d3 * d4 < 0)
    ends = np.minimum(
        np.minimum(_point_segment(a, c, d), _point_segment(b, c, d)),
        np.minimum(_point_segment(c, a, b), _point_segment(d, a, b)),
    )
    return np.where(crossing, 0.0, ends)


class BimanualArm26(MuscleArms):
    """Two arm26 arms, ``left`` (mirrored) and ``right``."""

    arm_names = ("left", "right")
    mirrored = (True, False)

    def __init__(self, config: BimanualConfig) -> None:
        self.shoulders = (-config.shoulder_separation / 2, config.shoulder_separation / 2)
        super().__init__(config)
        upper, fore = [self.l1, 0.0], [self.l1 + self.l2, self.l2]  # metres per radian of (shoulder, elbow)
        self.levers = np.deg2rad(
            np.array([[*upper, *upper], [*upper, *fore], [*fore, *upper], [*fore, *fore]])
        )  # (pairs, joints): metres per degree of each joint

    def pair_distances(self, q: np.ndarray) -> np.ndarray:
        """Distances (..., 4) of the checked segment pairs at postures q (..., 4)."""
        p = self.forward(q)
        return np.stack(
            [segment_distance(p[..., i, :], p[..., j, :], p[..., k, :], p[..., m, :]) for i, j, k, m in PAIRS], -1
        )

    def clearance(self, q: np.ndarray) -> np.ndarray:
        d = self.pair_distances(np.asarray(q, dtype=float)).min(axis=-1)
        return np.where(d <= CONTACT_EPS, 0.0, d)

    def _sweep(self, qa: np.ndarray, qb: np.ndarray, da: np.ndarray, floor: float) -> tuple[np.ndarray, np.ndarray]:
        """Per step qa→qb (m, 4) with pair distances ``da`` at qa: does some pair's distance
        reach ``floor`` on it (certified), and the smallest distance evaluated."""
        rates = np.abs(qb - qa) @ self.levers.T  # (m, pairs)
        s = np.zeros(len(qa))
        d = da.copy()
        best = d.min(axis=1)
        reached = np.zeros(len(qa), dtype=bool)
        live = np.ones(len(qa), dtype=bool)
        for _ in range(SWEEP_MAX_ITER):
            m = d.min(axis=1)
            best = np.minimum(best, m)
            reached |= live & (m <= floor + SWEEP_TOL)
            live &= ~reached
            with np.errstate(divide="ignore", invalid="ignore"):
                ds = np.where(rates > 0, (d - floor) / rates, np.inf).min(axis=1)
            s = np.where(live, s + ds, s)
            live &= s < 1.0
            if not live.any():
                return reached, best
            idx = np.flatnonzero(live)
            d[idx] = self.pair_distances(qa[idx] + s[idx, None] * (qb[idx] - qa[idx]))
        return reached | live, best  # unresolved: counted as touching (conservative)

    def polyline_check(self, traj: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        traj, lengths = np.asarray(traj, dtype=float), np.asarray(lengths)
        n, t = traj.shape[:2]
        valid = np.arange(t)[None, :] < lengths[:, None]
        dist = np.full((n, t, len(PAIRS)), np.inf)
        dist[valid] = self.pair_distances(traj[valid])
        at = dist.min(axis=-1)  # (n, t) clearance at each posture
        steps = valid[:, 1:]  # step k − 1 → k, for k ≥ 1
        contact = np.zeros((n, t), dtype=bool)
        thick = np.zeros((n, t), dtype=bool)
        smallest = at.copy()
        contact[:, 0] = at[:, 0] <= SWEEP_TOL
        thick[:, 0] = at[:, 0] < self.thickness
        rows, cols = np.nonzero(steps)
        if len(rows):
            qa, qb, da = traj[rows, cols], traj[rows, cols + 1], dist[rows, cols]
            hit, low = self._sweep(qa, qb, da, 0.0)
            near, low_t = self._sweep(qa, qb, da, self.thickness)
            contact[rows, cols + 1] = hit | (at[rows, cols + 1] <= SWEEP_TOL)
            thick[rows, cols + 1] = near | hit | (at[rows, cols + 1] < self.thickness)
            smallest[rows, cols + 1] = np.minimum(at[rows, cols + 1], np.minimum(low, low_t))
        first = np.where(contact.any(axis=1), contact.argmax(axis=1), -1)
        upto = (first[:, None] < 0) | (np.arange(t)[None, :] <= first[:, None])
        smallest = np.where(upto & valid, smallest, np.inf).min(axis=1)
        return np.where(smallest <= CONTACT_EPS, 0.0, smallest), first, (thick & upto & valid).any(axis=1)

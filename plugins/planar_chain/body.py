"""Single planar arms beside an immobile trunk: ``one-arm-planar`` (two links) and
``three-link-planar`` (three links), one class, :class:`PlanarChain`.

Geometry. An arm of ``links`` equal segments (``segment_length`` L) hangs from the
shoulder at the origin (0, 0), beside an immobile trunk segment from (0, 0) to (L, 0)
(the two-arm body's body segment CD). Angles are the two-arm body's left arm's, in
degrees: joint 0 is the shoulder's absolute angle from +x; every further joint k is the
interior angle at its joint (180° = straight), so link k's absolute angle is
a_k = a_{k−1} + q_k − 180°. :meth:`PlanarChain.forward` gives the points from the hand to
the trunk end: the hand tip, the joints down the arm, the shoulder (0, 0), the trunk end
(L, 0) — links + 2 points (two links: hand A, elbow B, shoulder C, trunk end D). The
segments join consecutive points; the checked pairs are every non-adjacent pair of
segments (links and trunk): AB–CD for two links; hand–upper arm, hand–trunk and
forearm–trunk for three. Every joint has the limits [joint_min, joint_max] (default
20°–180°, the two-arm body's). One effector, ``"arm"``, moves every joint; its tip is
point 0. These bodies have no touch sensors (``touch_bits`` has no words) and no touch
surface: they are not ``TouchBody``, which the self-touch tasks need.

Redundancy rule (three links). A hand position has a one-parameter family of postures;
:meth:`PlanarChain.hand_ik` parametrises it by the absolute angle φ of the last link,
sampled every 360°/``ik_candidates`` (1° by default) from 0°, then one more: the
equal-bends posture (every interior angle 180° − δ, which puts the tip L(1 + 2 cos δ)
from the shoulder at bearing a₀ − δ, so φ = bearing − δ), the middle of the valid φ of a
target near full reach, whose valid φ is narrower than the grid's step there. For each φ
the wrist is at tip − L(cos φ, sin φ) and the first two links follow from the two-link
closed form. A candidate is valid when the wrist is within reach and every joint inside the limits;
the valid candidate of largest clearance is chosen — so a safe one whenever one exists
(a safe posture's clearance is at least the thickness, every other valid one's below
it) — the first in that order (grid, then equal bends) on a tie. A target is valid when some candidate is.
"""

from __future__ import annotations

import hashlib
import json
from typing import ClassVar

import numpy as np
from pydantic import Field, model_validator

from callosum.api import BoxBody, ComponentConfig, Effector
from callosum.plugins.planar_chain import kernels as K

__all__ = ["OneArmPlanarConfig", "PlanarChain", "PlanarChainConfig", "ThreeLinkPlanarConfig"]


class PlanarChainConfig(ComponentConfig):
    """The shared config of the planar chains; a subclass fixes the body's name and links."""

    body_name: ClassVar[str]
    links: ClassVar[int]

    segment_length: float = Field(1.0, gt=0, description="length of every segment (links and trunk)")
    thickness: float = Field(1 / 6, gt=0, description="near-colliding distance threshold")
    joint_min: float = Field(20.0, ge=0, lt=360, description="lower joint limit, degrees")
    joint_max: float = Field(180.0, gt=0, le=360, description="upper joint limit, degrees")

    @model_validator(mode="after")
    def _limits_ordered(self) -> "PlanarChainConfig":
        if self.joint_min >= self.joint_max:
            raise ValueError(f"joint_min ({self.joint_min}) must be below joint_max ({self.joint_max})")
        return self


class OneArmPlanarConfig(PlanarChainConfig):
    """``one-arm-planar``: one two-link arm beside the trunk."""

    body_name: ClassVar[str] = "one-arm-planar"
    links: ClassVar[int] = 2


class ThreeLinkPlanarConfig(PlanarChainConfig):
    """``three-link-planar``: one redundant three-link arm beside the trunk."""

    body_name: ClassVar[str] = "three-link-planar"
    links: ClassVar[int] = 3

    ik_candidates: int = Field(
        360, ge=1, description="hand_ik's grid of last-link angles per target: 360°/ik_candidates apart"
    )


class PlanarChain(BoxBody):
    """Kinematics and collision geometry of one planar arm of ``config.links`` links;
    every method takes batches of postures (..., links)."""

    def __init__(self, config: PlanarChainConfig) -> None:
        self.config = config
        self.name = config.body_name
        self.n_joints = config.links
        self.length = config.segment_length
        self.thickness = config.thickness
        self.joint_limits = (config.joint_min, config.joint_max)
        self.segments = tuple((i, i + 1) for i in range(self.n_joints + 1))  # hand … shoulder, trunk
        self.effectors = (Effector("arm", tuple(range(self.n_joints)), 0, self.joint_limits),)
        self.pairs = K.chain_pairs(self.n_joints)
        self.levers = K.chain_levers(self.n_joints)

    def params_hash(self) -> str:
        """Content hash of everything that shapes the geometry (cache keys use it)."""
        blob = json.dumps({"body": self.name, **self.config.model_dump()}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def _flat(self, q: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.asarray(q, dtype=float).reshape(-1, self.n_joints))

    def forward(self, q: np.ndarray) -> np.ndarray:
        """Chain points (..., links + 2, 2) of postures (..., links): hand tip first, then
        down the arm to the shoulder (0, 0), then the trunk end (L, 0)."""
        shape = np.shape(q)[:-1]
        return K.forward_batch(self._flat(q), self.length).reshape(*shape, self.n_joints + 2, 2)

    def hand_ik(self, tips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Postures (n, links) putting the hand tip at ``tips`` (n, 1, 2); validity (n, 1).

        Two links: the closed form of the two-arm body's left arm (the elbow's interior
        angle by the law of cosines, in [0°, 180°]; the shoulder (180° − elbow)/2 beyond
        the target's bearing, moved by whole turns into [joint_min, joint_min + 360)).
        Three links: the redundancy rule of the module docstring. Valid: in reach and
        every joint inside the limits. An invalid target still gets a finite posture (for
        three links the one whose last link points along the target's bearing).
        """
        if self.n_joints not in (2, 3):
            raise NotImplementedError(f"hand_ik is defined for 2 or 3 links, not {self.n_joints}")
        tips = np.ascontiguousarray(np.asarray(tips, dtype=float).reshape(-1, 2))
        lo, hi = self.joint_limits
        candidates = getattr(self.config, "ik_candidates", 1)
        q, valid = K.hand_ik(tips, self.n_joints, self.length, lo, hi, self.pairs, candidates)
        return q, valid[:, None]

    def clearance(self, q: np.ndarray) -> np.ndarray:
        """Shortest distance (...,) over the checked segment pairs (0 when intersecting)."""
        return K.clearance_batch(self._flat(q), self.length, self.pairs).reshape(np.shape(q)[:-1])

    def polyline_check(self, traj: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Certified continuous check of NaN-padded joint-space polylines (n, T, links)
        with ``lengths`` (n,), by conservative advancement on the levers of
        ``kernels.chain_levers``: per path the smallest clearance evaluated, the index of
        the posture ending the first step in contact (0 = the start, -1 = never; checking
        stops there) and whether the clearance falls below the thickness on the way.
        Nothing between samples is missed. Out of bounds needs no sweep: the limits are
        a box, so a straight step leaves it only if an end posture does."""
        traj = np.ascontiguousarray(traj, dtype=float)
        lengths = np.asarray(lengths, dtype=np.int64)
        return K.polyline_clearance(traj, lengths, self.thickness, self.length, self.pairs, self.levers)

    def grid_labels(self, resolution: int) -> np.ndarray:
        """Codes (uint8, shape (resolution,) * links) of every cell of the dense grid over
        the joint limits, by its centre posture (the same contact threshold as classify)."""
        centres = self.cell_centres(resolution)
        flat = K.grid_labels(centres, self.n_joints, self.length, self.thickness, self.pairs)
        return flat.reshape((resolution,) * self.n_joints)

    def touch_bits(self, labels: np.ndarray) -> np.ndarray:
        """No touch sensors: (cells, 0) uint64."""
        return np.zeros((np.asarray(labels).size, 0), dtype=np.uint64)

"""The two-arm planar body of DESIGN §1: two 2-joint arms on an immobile body segment."""

from __future__ import annotations

import hashlib
import json

import numpy as np
from pydantic import Field, SerializerFunctionWrapHandler, model_serializer, model_validator

from callosum.api import BoxBody, ComponentConfig, Effector
from callosum.plugins.two_arm_planar import kernels as K
from callosum.plugins.two_arm_planar import touch

SAFE, NEAR, COLLIDING, OUT_OF_BOUNDS = K.SAFE, K.NEAR, K.COLLIDING, K.OUT_OF_BOUNDS
LABELS = ("safe", "near", "colliding", "out of bounds")
MAX_PER_SIDE = 64  # 448 sensors, 7 mask words per cell: spacing 1/64, far below the 1/6 radius


class TwoArmPlanarConfig(ComponentConfig):
    segment_length: float = Field(1.0, gt=0, description="length of every segment")
    thickness: float = Field(1 / 6, gt=0, description="near-colliding distance threshold")
    joint_min: float = Field(20.0, ge=0, lt=360, description="lower joint limit, degrees")
    joint_max: float = Field(180.0, gt=0, le=360, description="upper joint limit, degrees")
    sensor_radius: float = Field(1 / 6, gt=0, description="touch-sensor half-disc radius")
    sensors_per_side: int = Field(
        touch.PER_SIDE,
        ge=1,
        le=MAX_PER_SIDE,
        description="touch sensors per side of the surface (7 sides; 8 = DESIGN's 56 sensors), "
        "spaced 1/sensors_per_side apart; the radius stays sensor_radius",
    )

    @model_validator(mode="after")
    def _limits_ordered(self) -> "TwoArmPlanarConfig":
        if self.joint_min >= self.joint_max:
            raise ValueError(f"joint_min ({self.joint_min}) must be below joint_max ({self.joint_max})")
        return self

    @model_serializer(mode="wrap")
    def _omit_default_density(self, handler: SerializerFunctionWrapHandler) -> dict[str, object]:
        """At its default the sensor density is left out of the dumped config, so that the
        config tables and map/touch cache keys (``params_hash``) of bodies from before
        the field existed stay the same (docs/decisions.md, "Touch sensors")."""
        data: dict[str, object] = handler(self)
        if self.sensors_per_side == touch.PER_SIDE:
            data.pop("sensors_per_side", None)
        return data


class TwoArmPlanar(BoxBody):
    """Kinematics and collision geometry; every method takes batches of postures (n, 4)."""

    n_joints = 4
    point_names = ("A", "B", "C", "D", "E", "F")
    segments = ((0, 1), (1, 2), (2, 3), (3, 4), (4, 5))  # AB, BC, CD, DE, EF
    arc_length = touch.ARC_LENGTH  # the touch surface: arc positions s ∈ [0, arc_length] (DESIGN §3)

    def __init__(self, config: TwoArmPlanarConfig) -> None:
        self.config = config
        self.length = config.segment_length
        self.thickness = config.thickness
        self.joint_limits = (config.joint_min, config.joint_max)
        self.effectors = (  # the hand tips are the chain's ends, A and F
            Effector("left", (0, 1), 0, self.joint_limits),
            Effector("right", (2, 3), 5, self.joint_limits),
        )
        self.sensors_per_side = config.sensors_per_side
        self.n_sensors = touch.N_SIDES * config.sensors_per_side

    def params_hash(self) -> str:
        """Content hash of everything that shapes the geometry (cache keys use it)."""
        blob = json.dumps({"body": "two-arm-planar", **self.config.model_dump()}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def forward(self, q: np.ndarray) -> np.ndarray:
        """Chain points A..F, shape (..., 6, 2), for postures (..., 4) in degrees."""
        q = np.asarray(q, dtype=float)
        r = np.radians
        L = self.length
        a1, a2 = r(q[..., 0]), r(q[..., 0] + q[..., 1] - 180.0)
        a3, a4 = r(q[..., 2]), r(q[..., 2] + q[..., 3] - 180.0)
        b = np.stack([L * np.cos(a1), L * np.sin(a1)], -1)
        e = np.stack([L - L * np.cos(a3), L * np.sin(a3)], -1)
        a = b + np.stack([L * np.cos(a2), L * np.sin(a2)], -1)
        f = e + np.stack([-L * np.cos(a4), L * np.sin(a4)], -1)
        c = np.zeros_like(b)
        d = np.broadcast_to(np.array([L, 0.0]), b.shape)
        return np.stack([a, b, c, d, e, f], -2)

    def hand_ik(self, tips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Postures (n, 4) putting hand tips A and F at ``tips`` (n, 2, 2); per-arm validity (n, 2).

        With equal segments the elbow's interior angle follows from the law of cosines,
        unique in [0°, 180°]; the shoulder sits (180° − elbow)/2 beyond the target's
        bearing. The right arm is the left one mirrored (x → L − x). An arm is valid when
        its target is within reach and both its angles are inside the joint limits.
        """
        tips = np.asarray(tips, dtype=float)
        L = self.length
        x = np.stack([tips[:, 0, 0], L - tips[:, 1, 0]], -1)
        y = tips[:, :, 1]
        c = 1.0 - (x**2 + y**2) / (2 * L * L)
        elbow = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
        shoulder = np.degrees(np.arctan2(y, x)) + (180.0 - elbow) / 2
        q = np.stack([shoulder[:, 0], elbow[:, 0], shoulder[:, 1], elbow[:, 1]], -1)
        lo, hi = self.joint_limits
        inside = (shoulder >= lo) & (shoulder <= hi) & (elbow >= lo) & (elbow <= hi)
        return q, (np.abs(c) <= 1.0 + 1e-12) & inside

    def clearance(self, q: np.ndarray) -> np.ndarray:
        """Shortest distance over the six checked segment pairs (0 when intersecting)."""
        q2 = np.ascontiguousarray(np.asarray(q, dtype=float).reshape(-1, 4))
        return K.clearance_batch(q2, self.length, K.PAIRS).reshape(np.shape(q)[:-1])

    def polyline_check(self, traj: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Certified continuous check of joint-space polylines (conservative advancement).

        traj (n, T, 4) NaN-padded, lengths (n,). Returns per path the smallest clearance
        evaluated, the index of the posture ending the first step in contact (0 = the
        start posture itself, -1 = never; checking stops there), and whether the
        clearance falls below the thickness anywhere on the way (thick-arm contact).
        Nothing between samples is missed: see ``kernels.sweep_reaches``. Out of bounds
        needs no sweep: the joint limits are a box, so a straight step leaves it only if
        an end posture does.
        """
        traj = np.ascontiguousarray(traj, dtype=float)
        lengths = np.asarray(lengths, dtype=np.int64)
        return K.polyline_clearance(traj, lengths, self.thickness, self.length, K.PAIRS, K.LEVERS)

    def sensor_arcs(self) -> np.ndarray:
        """Arc positions (n_sensors,) of the sensor centres, in sensor-index order."""
        return touch.sensor_arcs(self.sensors_per_side)

    def touch_bits(self, labels: np.ndarray) -> np.ndarray:
        """Per cell of a labelled grid, (cells, ceil(n_sensors / 64)) uint64: the mask of
        the sensors its centre touches, bit k % 64 of word k // 64 for sensor k (one word
        for the default 56 sensors, two for 112)."""
        centres = self.cell_centres(labels.shape[0])
        return touch.touch_grid(centres, labels, self.length, self.config.sensor_radius, self.sensors_per_side)

    def touching_tip(self, q: np.ndarray, s: np.ndarray, radius: float) -> np.ndarray:
        """Which hand tip of postures q (..., 4), A = 0 or F = 5 (indices into ``forward``'s
        points), lies inside the half-disc of ``radius`` at arc position s (...,), or -1.
        The target rides on the body: it is placed on each posture's own segments."""
        return touch.touching_tip(self.forward(q), s, radius)

    def surface_frame(self, points: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Surface point (..., 2) and outward unit normal (..., 2) at arc positions s (...,)
        on chain points (..., 6, 2) of :meth:`forward` (DESIGN §3's walk)."""
        return touch.surface_frame(points, s)

    def grid_labels(self, resolution: int) -> np.ndarray:
        """Label every cell of an r⁴ grid over the joint limits by its centre posture."""
        return K.grid_labels(self.cell_centres(resolution), self.length, self.thickness, K.PAIRS)


def require_two_arm(body: object, component: str) -> None:
    """A component written for this body's geometry refuses any other in one line."""
    if not isinstance(body, TwoArmPlanar):
        raise ValueError(
            f"{component} is written for the two-arm planar body's geometry; body {type(body).__name__} is not "
            "one (the nf1 and straight-line planners plan any body)"
        )

"""Body ``reacher-with-post``: one planar two-link arm reaching around a fixed round post.

The shoulder sits at the origin. Joint 0 is the shoulder's absolute angle, joint 1 the
elbow's interior angle (180° = straight), both in degrees — the convention of the
built-in two-arm body's arms. The post is a disc; the arm touches it when either link
comes within the disc's radius of its centre. Nothing else collides: with the elbow at
20° or more the two links of one arm never meet.

Every method takes batches of postures (..., 2); it is plain vectorised numpy.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
from pydantic import Field, model_validator

from callosum.api import COLLIDING, NEAR, OUT_OF_BOUNDS, SAFE, Array, ComponentConfig, Effector

CONTACT = 1e-12  # a clearance at or below this is contact (classify: colliding)
SWEEP_TOL = 1e-9  # a sweep stops as "reached" once a link's gap is this close to its floor
SWEEP_MAX_ITER = 10_000  # a sweep still short of the end after this many steps counts as reached


class ReacherConfig(ComponentConfig):
    segment_length: float = Field(1.0, gt=0, description="length of each of the two links")
    thickness: float = Field(1 / 6, gt=0, description="near-colliding distance threshold")
    joint_min: float = Field(20.0, ge=0, lt=360, description="lower joint limit, degrees")
    joint_max: float = Field(180.0, gt=0, le=360, description="upper joint limit, degrees")
    post_x: float = Field(0.2, description="x of the post's centre (the shoulder is at the origin)")
    post_y: float = Field(1.3, description="y of the post's centre")
    post_radius: float = Field(0.3, gt=0, description="radius of the post")

    @model_validator(mode="after")
    def _limits_ordered(self) -> "ReacherConfig":
        if self.joint_min >= self.joint_max:
            raise ValueError(f"joint_min ({self.joint_min}) must be below joint_max ({self.joint_max})")
        return self


def segment_distance(p: Array, a: Array, b: Array) -> Array:
    """Distance (...,) from points p (2,) or (..., 2) to the segments a → b (..., 2)."""
    ab, ap = b - a, p - a
    t = np.clip(np.sum(ap * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab, axis=-1)


class ReacherWithPost:
    """A two-link arm and a round post; postures (..., 2) in degrees."""

    n_joints = 2
    point_names = ("hand", "elbow", "shoulder")
    segments = ((0, 1), (1, 2))  # forearm, upper arm

    def __init__(self, config: ReacherConfig) -> None:
        self.config = config
        self.length = config.segment_length
        self.thickness = config.thickness
        self.joint_limits = (config.joint_min, config.joint_max)
        self.post = np.array([config.post_x, config.post_y])
        self.radius = config.post_radius
        self.effectors = (Effector("arm", (0, 1), 0, self.joint_limits),)  # tip 0: the hand

    def params_hash(self) -> str:
        """Content hash of everything that shapes the geometry (cache keys use it)."""
        blob = json.dumps({"body": "reacher-with-post", **self.config.model_dump()}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    # kinematics

    def forward(self, q: Array) -> Array:
        """Points (hand, elbow, shoulder), shape (..., 3, 2), of postures (..., 2)."""
        q = np.asarray(q, dtype=float)
        upper, fore = np.radians(q[..., 0]), np.radians(q[..., 0] + q[..., 1] - 180.0)
        elbow = self.length * np.stack([np.cos(upper), np.sin(upper)], -1)
        hand = elbow + self.length * np.stack([np.cos(fore), np.sin(fore)], -1)
        return np.stack([hand, elbow, np.zeros_like(elbow)], -2)

    def hand_ik(self, tips: Array) -> tuple[Array, Array]:
        """Postures (n, 2) putting the hand at ``tips`` (n, 1, 2); validity (n, 1).

        With equal links the elbow's interior angle follows from the law of cosines,
        unique in [0°, 180°]; the shoulder sits (180° − elbow)/2 beyond the target's
        bearing (wrapped into [joint_min, joint_min + 360°)). Valid: the target is within
        reach and both angles are inside the joint limits."""
        tips = np.asarray(tips, dtype=float)
        x, y = tips[:, 0, 0], tips[:, 0, 1]
        c = 1.0 - (x**2 + y**2) / (2 * self.length**2)
        elbow = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
        lo = self.joint_limits[0]
        shoulder = lo + np.mod(np.degrees(np.arctan2(y, x)) + (180.0 - elbow) / 2 - lo, 360.0)
        q = np.stack([shoulder, elbow], -1)
        valid = (np.abs(c) <= 1.0 + 1e-12) & self.in_bounds(q)
        return q, valid[:, None]

    def in_bounds(self, q: Array) -> Array:
        lo, hi = self.joint_limits
        q = np.asarray(q, dtype=float)
        return np.all((q >= lo) & (q <= hi), axis=-1)

    # collision geometry

    def link_gaps(self, q: Array) -> Array:
        """Per link (forearm, upper arm), the distance from the link to the post's centre
        minus its radius, shape (..., 2): negative inside the post."""
        p = self.forward(q)
        gaps = [segment_distance(self.post, p[..., a, :], p[..., b, :]) for a, b in self.segments]
        return np.stack(gaps, -1) - self.radius

    def clearance(self, q: Array) -> Array:
        """Distance (...,) from the arm to the post; 0 when a link reaches into it."""
        return np.maximum(self.link_gaps(q).min(axis=-1), 0.0)

    def classify(self, q: Array) -> Array:
        """Codes (...,) uint8: SAFE, NEAR (closer than thickness), COLLIDING, OUT_OF_BOUNDS."""
        q = np.asarray(q, dtype=float)
        c = self.clearance(q)
        codes = np.where(c <= CONTACT, COLLIDING, np.where(c < self.thickness, NEAR, SAFE))
        return np.where(self.in_bounds(q), codes, OUT_OF_BOUNDS).astype(np.uint8)

    # the certified continuous check

    def link_rates(self, qa: Array, qb: Array) -> Array:
        """How fast (per unit of the path parameter s) each link's gap can change on the
        straight joint-space segment q(s) = qa + s (qb − qa), shape (n, 2).

        A point at distance d from a joint that turns by Δθ radians moves at most d·|Δθ|.
        Every upper-arm point is within one length of the shoulder, which turns by Δq0;
        a forearm point rides on the elbow (moving at most L·|Δq0|) and lies within one
        length of it, and the forearm's absolute angle q0 + q1 − 180° turns by Δq0 + Δq1.
        A link's distance to the post changes no faster than its fastest point moves."""
        d = np.radians(np.asarray(qb, dtype=float) - np.asarray(qa, dtype=float))
        upper = self.length * np.abs(d[:, 0])
        return np.stack([upper + self.length * np.abs(d[:, 0] + d[:, 1]), upper], -1)

    def sweep(self, qa: Array, qb: Array, gap_a: Array, floor: float) -> tuple[Array, Array]:
        """Does either link's gap fall to ``floor`` on the segment qa → qb (n, 2)?

        Conservative advancement: no gap can fall to the floor before s + (gap − floor) /
        rate, so the sweep steps by the smallest such advance and re-evaluates, until it
        passes the end (not reached) or a gap is within SWEEP_TOL of the floor (reached).
        Nothing between evaluations is missed. ``gap_a`` (n, 2) holds the gaps at qa; the
        end qb is the caller's to check. Returns (reached (n,), smallest gap evaluated (n,))."""
        qa, qb = np.asarray(qa, dtype=float), np.asarray(qb, dtype=float)
        rates = self.link_rates(qa, qb)
        reached = np.zeros(len(qa), dtype=bool)
        smallest = gap_a.min(axis=1)
        live, s, gap = np.arange(len(qa)), np.zeros(len(qa)), gap_a
        for _ in range(SWEEP_MAX_ITER):
            low = gap.min(axis=1)
            smallest[live] = np.minimum(smallest[live], low)
            hit = low <= floor + SWEEP_TOL
            reached[live[hit]] = True
            with np.errstate(divide="ignore", invalid="ignore"):
                advance = np.where(rates[live] > 0, (gap - floor) / rates[live], np.inf).min(axis=1)
            s = s + advance
            go = ~hit & (s < 1.0)
            live, s = live[go], s[go]
            if not len(live):
                break
            gap = self.link_gaps(qa[live] + s[:, None] * (qb[live] - qa[live]))
        else:
            reached[live] = True  # a gap hovering just above the floor: call it reached
        return reached, smallest

    def polyline_check(self, traj: Array, lengths: Array) -> tuple[Array, Array, Array]:
        """Certified continuous check of NaN-padded paths (n, T, 2) with ``lengths`` (n,).

        Per path: the smallest clearance evaluated (an upper bound of the true minimum),
        the index of the posture ending the first step in contact (0 = the start itself,
        -1 = never; checking stops there), and whether the clearance falls below the
        thickness anywhere on the way (thick-arm contact; certified like contact). Out of
        bounds needs no sweep: the limits are a box, so a straight step leaves it only if
        an end posture does."""
        traj = np.asarray(traj, dtype=float)
        lengths = np.asarray(lengths, dtype=np.int64)
        gap_a = self.link_gaps(traj[:, 0])
        smallest = gap_a.min(axis=1)
        first = np.where(smallest <= SWEEP_TOL, 0, -1)
        thick = smallest < self.thickness
        for t in range(traj.shape[1] - 1):
            live = np.flatnonzero((t + 1 < lengths) & (first < 0))
            if not len(live):
                break
            qa, qb = traj[live, t], traj[live, t + 1]
            gap_b = self.link_gaps(qb)
            low = gap_b.min(axis=1)
            smallest[live] = np.minimum(smallest[live], low)
            ended = low <= SWEEP_TOL
            first[live[ended]] = t + 1
            thin = ~thick[live] & ~ended
            thick[live[thin & (low < self.thickness)]] = True
            todo = thin & (low >= self.thickness)
            if todo.any():  # does the step come within thickness between its ends?
                below, m = self.sweep(qa[todo], qb[todo], gap_a[live[todo]], self.thickness)
                thick[live[todo]] = below
                smallest[live[todo]] = np.minimum(smallest[live[todo]], m)
            todo = thick[live] & ~ended
            if todo.any():  # only a step that comes within thickness can reach contact
                hit, m = self.sweep(qa[todo], qb[todo], gap_a[live[todo]], 0.0)
                first[live[todo][hit]] = t + 1
                smallest[live[todo]] = np.minimum(smallest[live[todo]], m)
            gap_a[live] = gap_b
        thick |= first >= 0
        return np.maximum(smallest, 0.0), first, thick

    def segment_clear(self, qa: Array, qb: Array) -> Array:
        """Certified: is each straight joint-space segment qa → qb (n, 2) free of contact?"""
        qa, qb = np.atleast_2d(qa).astype(float), np.atleast_2d(qb).astype(float)
        gap_a, gap_b = self.link_gaps(qa), self.link_gaps(qb)
        clear = (gap_a.min(axis=1) > SWEEP_TOL) & (gap_b.min(axis=1) > SWEEP_TOL)
        todo = np.flatnonzero(clear)
        if len(todo):
            clear[todo] = ~self.sweep(qa[todo], qb[todo], gap_a[todo], 0.0)[0]
        return clear

    # configuration-space grids

    def cell_centres(self, resolution: int) -> Array:
        """Centres (resolution,) of the grid cells along one joint."""
        lo, hi = self.joint_limits
        return lo + (hi - lo) / resolution * (np.arange(resolution) + 0.5)

    def grid_labels(self, resolution: int) -> Array:
        """Codes (resolution, resolution) of every cell, by its centre posture."""
        centres = self.cell_centres(resolution)
        grid = np.stack(np.meshgrid(centres, centres, indexing="ij"), -1)
        return self.classify(grid)

    def touch_bits(self, labels: Array) -> Array:
        """No touch sensors: (cells, 0) uint64."""
        return np.zeros((np.asarray(labels).size, 0), dtype=np.uint64)

"""MotorNet's muscle-driven arm26 as callosum bodies: the state, its step and the geometry.

:class:`MuscleArms` places ``k`` copies of MotorNet's ``RigidTendonArm26`` (two joints,
six ``RigidTendonHillMuscle`` muscles each) in the plane; ``motornet-arm26`` is one arm
at the origin, ``motornet-bimanual-arm26`` (:mod:`callosum_motornet.bimanual`) two,
mirrored about the midline. It is a callosum :class:`~callosum.api.StatefulBody`:

- the **state** is MotorNet's own: ``{"joint": (k·n, 4) angles and velocities (rad,
  rad/s), "muscle": (k·n, 7, 6) activation, length, velocity, forces …, "geometry":
  (k·n, 4, 6) musculotendon lengths, velocities and moment arms, "cartesian",
  "fingertip"}`` (float32 tensors; arm ``a``'s n rows are ``a·n … a·n + n − 1``);
- the network's ``n_controls = 6k`` outputs are the muscle excitations, arm by arm;
- one step is MotorNet's own integration, :meth:`motornet.effector.Effector.step`;
- the **posture** it exposes is each arm's (shoulder, elbow) angles in degrees, in
  MotorNet's convention (shoulder from the arm's outward horizontal, elbow relative), so
  that every posture-level consumer reads joint angles and nothing more.

Geometry in metres: arm ``a``'s shoulder at (x_a, 0); its points in MotorNet's frame,
(l1 cos s, l1 sin s) and that plus l2 (cos(s + e), sin(s + e)), are mirrored (x → −x)
for a left arm. MotorNet's integration clips each joint to its limits (shoulder 0–135°,
elbow 0–155°, as float32 radians); the posture box ``joint_limits`` is their union,
0–155° (in degrees as :meth:`MuscleArms.posture` converts), so a rollout never leaves
it, and shoulder angles past 135° are box cells no movement reaches. Tasks sample within
each joint's own limits (``limits``).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

import motornet as mn
import numpy as np
import torch

from callosum.api import BoxBody, Effector

State = dict[str, torch.Tensor]
LIMITS_DEG = ((0.0, 135.0), (0.0, 155.0))  # MotorNet's RigidTendonArm26: shoulder, elbow


def make_effector(timestep: float, damping: float = 0.0) -> Any:
    """MotorNet's arm26 with rigid-tendon Hill muscles, as MotorNet's examples build it."""
    return mn.effector.RigidTendonArm26(muscle=mn.muscle.RigidTendonHillMuscle(), timestep=timestep, damping=damping)


def exposed_limits(effector: Any) -> np.ndarray:
    """(2, 2) the (lo, hi) degrees of each joint that MotorNet's float32 clipping lets a
    posture reach, converted as :meth:`MuscleArms.posture` converts."""
    lo = effector.pos_lower_bound.double().numpy()
    hi = effector.pos_upper_bound.double().numpy()
    return np.rad2deg(np.stack([lo, hi], axis=1))


class MuscleArms(BoxBody):
    """``k`` MotorNet arm26 arms; a subclass names them and places their shoulders."""

    arm_names: tuple[str, ...] = ("arm",)
    shoulders: tuple[float, ...] = (0.0,)  # x of each shoulder, m
    mirrored: tuple[bool, ...] = (False,)  # a left arm: MotorNet's x mirrored

    def __init__(self, config: Any) -> None:
        self.config = config
        self.effector = make_effector(config.timestep, config.damping)
        self.k = len(self.arm_names)
        self.n_joints = 2 * self.k
        self.n_controls = 6 * self.k
        self.min_excitation = float(self.effector.muscle.min_activation)  # MotorNet clips excitations to [this, 1]
        self.l1, self.l2 = float(self.effector.skeleton.L1), float(self.effector.skeleton.L2)
        self.length = (self.l1 + self.l2) / 2  # the unit of workspace distances
        self.thickness = config.thickness
        self.limits = np.tile(exposed_limits(self.effector), (self.k, 1))  # (n_joints, 2): each joint's own
        self.joint_limits = (float(self.limits[:, 0].min()), float(self.limits[:, 1].max()))
        self.effectors = tuple(
            Effector(name, (2 * a, 2 * a + 1), 3 * a + 2, self.joint_limits) for a, name in enumerate(self.arm_names)
        )
        self.segments = tuple(pair for a in range(self.k) for pair in ((3 * a, 3 * a + 1), (3 * a + 1, 3 * a + 2)))

    def params_hash(self) -> str:
        blob = {"body": type(self).__name__, "motornet": mn.__version__, **self.config.model_dump()}
        return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]

    # -- the state: MotorNet's, stepped by MotorNet -------------------------------------

    def initial_state(self, q: np.ndarray) -> State:
        """MotorNet's state at rest at postures q (n, n_joints): ``Effector.reset`` with
        these joint angles (float32 radians), zero velocity, muscles at minimum activation."""
        q = np.asarray(q, dtype=float)
        per_arm = np.concatenate([q[:, 2 * a : 2 * a + 2] for a in range(self.k)])  # (k·n, 2), arm-major
        return self.rest_state(torch.tensor(np.deg2rad(per_arm), dtype=torch.float32))

    def rest_state(self, angles: torch.Tensor) -> State:
        """MotorNet's state at rest at joint angles (rows, 2), radians: what ``reset`` sets."""
        lo, hi = self.effector.pos_lower_bound, self.effector.pos_upper_bound
        angles = torch.minimum(torch.maximum(angles, lo), hi)
        self.effector.reset(options={"batch_size": len(angles), "joint_state": angles})
        return dict(self.effector.states)

    def step_state(self, state: State, out: np.ndarray) -> State:
        """One step of MotorNet's own integration under the excitations ``out`` (n, n_controls)."""
        return self.step_tensor(state, torch.as_tensor(np.asarray(out), dtype=torch.float32))

    def step_tensor(self, state: State, excitation: torch.Tensor) -> State:
        """:meth:`step_state` on a tensor (n, n_controls), differentiable: the effector's
        ``step`` from ``state``, which it leaves untouched."""
        n = len(excitation)
        u = excitation.reshape(n, self.k, 6).transpose(0, 1).reshape(self.k * n, 6) if self.k > 1 else excitation
        self.effector.states = dict(state)
        self.effector.step(u)
        return dict(self.effector.states)

    def posture(self, state: State) -> np.ndarray:
        """Each arm's (shoulder, elbow) angles in degrees, (n, n_joints)."""
        joint = state["joint"][:, :2].detach().double().numpy()
        return np.concatenate(np.split(np.rad2deg(joint), self.k), axis=1)

    def hand_tensor(self, state: State) -> torch.Tensor:
        """Each arm's hand, (n, k, 2) metres in the body's frame, differentiable."""
        tip = state["fingertip"]
        n = len(tip) // self.k
        hands = []
        for a in range(self.k):
            xy = tip[a * n : (a + 1) * n]
            sign = -1.0 if self.mirrored[a] else 1.0
            hands.append(torch.stack([self.shoulders[a] + sign * xy[:, 0], xy[:, 1]], dim=1))
        return torch.stack(hands, dim=1)

    def proprioception(self, state: State) -> torch.Tensor:
        """MotorNet's proprioception per arm, (n, k, 12): muscle lengths over their optimal
        lengths and velocities over vmax (``Environment.get_proprioception``)."""
        muscle = self.effector.muscle
        mlen = state["muscle"][:, 1, :] / muscle.l0_ce[0]
        mvel = state["muscle"][:, 2, :] / muscle.vmax[0]
        prop = torch.cat([mlen, mvel], dim=-1)
        return prop.reshape(self.k, -1, 12).transpose(0, 1)

    # -- geometry --------------------------------------------------------------------

    def forward(self, q: np.ndarray) -> np.ndarray:
        """Points (..., 3k, 2): each arm's shoulder, elbow and hand, metres."""
        q = np.deg2rad(np.asarray(q, dtype=float))
        points = []
        for a in range(self.k):
            s, e = q[..., 2 * a], q[..., 2 * a + 1]
            elbow = np.stack([self.l1 * np.cos(s), self.l1 * np.sin(s)], -1)
            hand = elbow + np.stack([self.l2 * np.cos(s + e), self.l2 * np.sin(s + e)], -1)
            sign = np.array([-1.0 if self.mirrored[a] else 1.0, 1.0])
            origin = np.array([self.shoulders[a], 0.0])
            for p in (np.zeros_like(elbow), elbow, hand):
                points.append(origin + sign * p)
        return np.stack(points, axis=-2)

    def hand_ik(self, tips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The one posture per arm with the elbow in 0–180° (MotorNet's elbow flexes one
        way): closed form; valid where in reach and inside the joint limits."""
        tips = np.asarray(tips, dtype=float)
        q = np.zeros(tips.shape[:-2] + (self.n_joints,))
        valid = np.zeros(tips.shape[:-1], dtype=bool)
        for a in range(self.k):
            x = (tips[..., a, 0] - self.shoulders[a]) * (-1.0 if self.mirrored[a] else 1.0)
            y = tips[..., a, 1]
            c = (x**2 + y**2 - self.l1**2 - self.l2**2) / (2 * self.l1 * self.l2)
            e = np.arccos(np.clip(c, -1.0, 1.0))
            s = np.arctan2(y, x) - np.arctan2(self.l2 * np.sin(e), self.l1 + self.l2 * np.cos(e))
            s = np.where(s < -np.pi / 2, s + 2 * np.pi, s)
            q[..., 2 * a], q[..., 2 * a + 1] = np.rad2deg(s), np.rad2deg(e)
            joints = q[..., 2 * a : 2 * a + 2]
            inside = np.all(
                (joints >= self.limits[2 * a : 2 * a + 2, 0]) & (joints <= self.limits[2 * a : 2 * a + 2, 1]), -1
            )
            valid[..., a] = (np.abs(c) <= 1.0) & inside
        return q, valid

    def grid_labels(self, resolution: int) -> np.ndarray:
        centres = self.cell_centres(resolution)
        grid = np.stack(np.meshgrid(*[centres] * self.n_joints, indexing="ij"), axis=-1)
        return self.classify(grid)

    def touch_bits(self, labels: np.ndarray) -> np.ndarray:
        return np.zeros((np.asarray(labels).size, 0), dtype=np.uint64)  # no touch sensors

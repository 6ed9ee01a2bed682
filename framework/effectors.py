"""What the framework reads of a body's effectors, and the default step dynamics.

Every consumer that needs a body's limbs (tasks, scoring, recordings, figures, probes,
the gymnasium environment) asks here, so that none assumes two arms or four joints;
and what a network drives (:func:`n_controls`, :func:`is_stateful`), so that none
assumes that a body's state is its posture.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeGuard

import numpy as np

from callosum.framework.contracts import Array

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, StatefulBody

ALL = "all"
"""The side of a unit or input that belongs to no one effector."""


def effector_names(body: Body) -> tuple[str, ...]:
    """The effectors' names, in the body's order."""
    return tuple(e.name for e in body.effectors)


def effector_tips(body: Body) -> list[int]:
    """Indices into :meth:`Body.forward`'s points of each effector's tip."""
    return [e.tip for e in body.effectors]


def effector_joints(body: Body) -> dict[str, tuple[int, ...]]:
    """Effector name → the joints it moves."""
    return {e.name: tuple(e.joints) for e in body.effectors}


def joint_mask(body: Body, mask: Array) -> Array:
    """Per-effector flags (..., n_effectors) spread onto the joints (..., n_joints): a
    joint is set when its effector is (a joint of no effector never is)."""
    mask = np.asarray(mask, dtype=bool)
    out = np.zeros(mask.shape[:-1] + (body.n_joints,), dtype=bool)
    for k, e in enumerate(body.effectors):
        out[..., list(e.joints)] = mask[..., k, None]
    return out


def per_effector_max(body: Body, values: Array) -> Array:
    """Per-joint values (..., n_joints) reduced to each effector's max (..., n_effectors)."""
    return np.stack([np.max(values[..., list(e.joints)], axis=-1) for e in body.effectors], axis=-1)


def kinematic_step(q: Array, out: Array, eta: float) -> Array:
    """Eq. 2, the default step dynamics: q + out, the step shortened to ``eta`` degrees
    (Euclidean in joint space) when it is longer."""
    size = np.linalg.norm(out, axis=-1, keepdims=True)
    move = np.where(size > eta, eta * out / np.maximum(size, 1e-300), out)
    return q + move


def advance(body: Body, q: Array, out: Array, eta: float) -> Array:
    """The body's own step (:class:`~callosum.framework.contracts.DynamicBody`) or the
    kinematic default."""
    if is_stateful(body):
        raise TypeError("a stateful body's state is more than its posture: drive it by its step_state")
    step = getattr(body, "step", None)
    return kinematic_step(q, out, eta) if step is None else step(q, out, eta)


def is_stateful(body: Body) -> TypeGuard[StatefulBody]:
    """Does the body carry a state beyond its posture
    (:class:`~callosum.framework.contracts.StatefulBody`)?"""
    return all(hasattr(body, m) for m in ("n_controls", "initial_state", "step_state", "posture"))


def n_controls(body: Body) -> int:
    """The network outputs that drive the body per step: a stateful body's
    ``n_controls`` (motor commands), else one per joint (degrees)."""
    return int(body.n_controls) if is_stateful(body) else body.n_joints

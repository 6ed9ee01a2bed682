"""The contract check of bodies (what :func:`callosum.framework.testing.check_component`
runs for kind ``body``): members and effectors, geometry on random postures, hand IK
round trips, the certified continuous check against dense sampling of random paths, the
step dynamics, grids and the determinism of ``params_hash()``; the first thing missing
or wrong a :class:`ContractError` of one line.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from pydantic import BaseModel

from callosum.framework.components import Component
from callosum.framework.contracts import Array, Body, Effector
from callosum.framework.effectors import ALL
from callosum.framework.testing_base import Checker, safe_postures

IK_POSTURES = 4  # safe postures whose tips hand_ik must place
GRID = 4  # cells per joint of the grids a body check labels (4^n_joints cells)
PATHS = 32  # random straight joint-space paths of the continuous check
CANDIDATES = 256  # random paths drawn to choose them from
COARSE = 100  # postures sampled along each candidate
DENSE = 400  # postures sampled along each chosen path
WAYPOINTS = 9  # the most postures of a path as polyline_check gets it (8 straight steps)
TOUCHING = 1e-9  # a sampled clearance at or below this is contact


def check_body(check: Checker, b: Body, body: str, task: str) -> None:
    """Members, geometry on random postures, IK round trips, continuous checks, step, grids."""
    rng = np.random.default_rng(0)
    j, (lo, hi) = b.n_joints, b.joint_limits
    check.expect(
        isinstance(j, (int, np.integer)) and not isinstance(j, bool) and j > 0,
        f"n_joints must be a positive int, got {j!r}",
    )
    check.expect(lo < hi, f"joint_limits must be (lo, hi) with lo < hi, got {b.joint_limits!r}")
    check.expect(b.length > 0 and b.thickness > 0, "length and thickness must be positive")
    safe, _ = safe_postures(check, b, 4, rng)
    q = rng.uniform(lo, hi, size=(64, j))
    codes = b.classify(q)
    clear = check.shape("clearance(q (64, n_joints))", check.call("clearance(q)", b.clearance, q), (64,))
    check.expect((clear >= 0).all(), "clearance must be ≥ 0")
    check.expect((clear[codes == 0] >= b.thickness).all(), "a safe posture has clearance below thickness")
    check.expect((clear[codes == 2] <= TOUCHING).all(), "a colliding posture has clearance above 0")
    check.expect(check.call("in_bounds(q)", b.in_bounds, q).all(), "in_bounds is False for postures inside the limits")
    outside = safe.copy()
    outside[:, 0] = hi + 10.0
    check.expect(not b.in_bounds(outside).any(), "in_bounds is True for a posture outside the joint limits")
    check.expect((b.classify(outside) == 3).all(), "classify must give 3 (out of bounds) outside the joint limits")
    points = np.asarray(check.call("forward(q)", b.forward, safe))
    check.expect(
        points.ndim == 3 and points.shape[0] == 4 and points.shape[2] == 2,
        f"forward(q (4, n_joints)) must give points (4, P, 2), got {points.shape}",
    )
    check.expect(np.isfinite(points).all(), "forward gives non-finite points")
    check.expect(
        all(0 <= a < points.shape[1] and 0 <= c < points.shape[1] for a, c in b.segments),
        f"segments must index the {points.shape[1]} points of forward()",
    )
    check_effectors(check, b, points.shape[1])
    check_hand_ik(check, b, rng)
    path = np.stack([safe, safe], axis=1)
    result = check.call("polyline_check(traj, lengths)", b.polyline_check, path, np.full(4, 2, dtype=np.int64))
    check.expect(len(result) == 3, "polyline_check must return (clearance, first contact index, thick contact)")
    _, hit, thick = (np.asarray(r) for r in result)
    check.expect(
        hit.shape == (4,) and (hit == -1).all(), f"polyline_check finds contact on a resting safe posture: {hit}"
    )
    check.expect(not thick.any(), "polyline_check reports thick contact on a resting safe posture")
    colliding = q[codes == 2][:1]
    if len(colliding):
        hit = b.polyline_check(np.stack([colliding, colliding], axis=1), np.array([2]))[1]
        check.expect(hit[0] == 0, f"polyline_check must report contact at index 0 for a colliding start, got {hit[0]}")
    clear_seg = check.shape("segment_clear(qa, qb)", check.call("segment_clear", b.segment_clear, safe, safe), (4,))
    check.expect(clear_seg.all(), "segment_clear is False for a zero-length segment at a safe posture")
    check_continuous(check, b, rng)
    check_step(check, b, safe, rng)
    centres = check.shape("cell_centres(4)", check.call("cell_centres(4)", b.cell_centres, GRID), (GRID,))
    check.expect(
        (np.diff(centres) > 0).all() and lo < centres[0] and centres[-1] < hi,
        f"cell_centres must increase strictly inside the limits, got {centres}",
    )
    labels = check.shape("grid_labels(4)", check.call("grid_labels(4)", b.grid_labels, GRID), (GRID,) * j)
    grid = np.stack(np.meshgrid(*[centres] * j, indexing="ij"), -1).reshape(-1, j)
    check.expect(
        np.array_equal(labels.ravel(), b.classify(grid)), "grid_labels disagree with classify at the cell centres"
    )
    bits = np.asarray(check.call("touch_bits(labels)", b.touch_bits, labels))
    check.expect(
        bits.ndim == 2 and bits.shape[0] == labels.size and bits.dtype == np.uint64,
        f"touch_bits(labels) must be (cells, words) uint64 with cells = {labels.size} "
        f"(words = 0 without touch sensors), got {bits.shape} {bits.dtype}",
    )


def check_effectors(check: Checker, b: Body, n_points: int) -> None:
    """``effectors``: a non-empty sequence of :class:`Effector` with unique names (none
    ``"all"``), disjoint joints within range(n_joints), a tip among the points of
    ``forward`` and limits inside ``joint_limits``."""
    effectors = b.effectors
    check.expect(
        isinstance(effectors, Sequence) and not isinstance(effectors, str) and len(effectors) > 0,
        f"effectors must be a non-empty sequence of callosum.api.Effector, got {effectors!r}",
    )
    for k, e in enumerate(effectors):
        check.expect(isinstance(e, Effector), f"effectors[{k}] must be a callosum.api.Effector, got {e!r}")
    names = [e.name for e in effectors]
    check.expect(all(isinstance(n, str) and n for n in names), f"effector names must be non-empty strs, got {names}")
    check.expect(len(set(names)) == len(names), f"effector names must be unique, got {names}")
    check.expect(ALL not in names, f"no effector may be named {ALL!r} (the side of units of no one effector)")
    (lo, hi), owner = b.joint_limits, dict[int, str]()
    for e in effectors:
        joints = e.joints
        check.expect(
            isinstance(joints, (tuple, list))
            and len(joints) > 0
            and all(_is_int(i) and 0 <= i < b.n_joints for i in joints),
            f"effector {e.name!r}: joints {joints!r} must be a non-empty tuple of indices into range({b.n_joints})",
        )
        for i in joints:
            check.expect(i not in owner, f"effectors {owner.get(i)!r} and {e.name!r} share joint {i}")
            owner[i] = e.name
        check.expect(
            _is_int(e.tip) and 0 <= e.tip < n_points,
            f"effector {e.name!r}: tip {e.tip!r} must index the {n_points} points of forward()",
        )
        limits = e.limits
        check.expect(
            isinstance(limits, (tuple, list)) and len(limits) == 2 and lo <= limits[0] < limits[1] <= hi,
            f"effector {e.name!r}: limits {limits!r} must be (lo, hi) with lo < hi inside joint_limits {b.joint_limits}",
        )


def check_hand_ik(check: Checker, b: Body, rng: np.random.Generator) -> None:
    """``hand_ik`` on the tips of safe postures inside the effectors' limits: shapes,
    every tip valid, and the postures put each tip back where it was (atol 1e-6)."""
    box_lo, box_hi = np.full(b.n_joints, float(b.joint_limits[0])), np.full(b.n_joints, float(b.joint_limits[1]))
    for e in b.effectors:
        box_lo[list(e.joints)], box_hi[list(e.joints)] = e.limits
    q = rng.uniform(box_lo, box_hi, size=(512, b.n_joints))
    safe = q[b.classify(q) == 0][:IK_POSTURES]
    check.expect(
        len(safe) == IK_POSTURES, f"only {len(safe)} of 512 postures inside the effectors' limits classify as safe"
    )
    tip = [e.tip for e in b.effectors]
    n_eff = len(tip)
    tips = np.asarray(b.forward(safe))[:, tip]
    result = check.call("hand_ik(tips)", b.hand_ik, tips)
    check.expect(len(result) == 2, "hand_ik must return (postures, validity)")
    q_ik = check.shape("hand_ik postures", result[0], (4, b.n_joints))
    valid = check.shape("hand_ik validity", result[1], (4, n_eff))
    check.expect(valid.dtype == bool, f"hand_ik validity must be bools, got {valid.dtype}")
    for k, e in enumerate(b.effectors):
        check.expect(valid[:, k].all(), f"hand_ik calls effector {e.name!r}'s tips of safe postures invalid")
    got = np.asarray(b.forward(q_ik))[:, tip]
    for k, e in enumerate(b.effectors):
        off = float(np.abs(got[:, k] - tips[:, k]).max())
        check.expect(
            off <= 1e-6,
            f"hand_ik's postures put effector {e.name!r}'s tip (point {e.tip} of forward) {off:.3g} off its target",
        )
        elo, ehi = e.limits
        inside = (q_ik[:, list(e.joints)] >= elo - 1e-9) & (q_ik[:, list(e.joints)] <= ehi + 1e-9)
        check.expect(inside.all(), f"hand_ik calls postures outside effector {e.name!r}'s limits {e.limits} valid")


def random_paths(b: Body, rng: np.random.Generator) -> tuple[Array, Array, Array]:
    """:data:`PATHS` random straight joint-space paths qa → qb (each (PATHS, n_joints)) and
    how many evenly spaced waypoints polyline_check gets of each: chosen from
    :data:`CANDIDATES` draws (every other one a step of up to 30° per joint from a safe
    posture, the rest between uniform postures), first up to a quarter whose coarse
    samples touch only strictly between the ends (given as one step: a check of the
    waypoints alone misses them), then the rest in the order drawn (3 or
    :data:`WAYPOINTS` waypoints, two of each in turn)."""
    lo, hi = b.joint_limits
    qa = rng.uniform(lo, hi, size=(CANDIDATES, b.n_joints))
    qb = rng.uniform(lo, hi, size=(CANDIDATES, b.n_joints))
    pool = rng.uniform(lo, hi, size=(CANDIDATES, b.n_joints))
    safe = pool[b.classify(pool) == 0][: CANDIDATES // 2]
    short = np.arange(0, CANDIDATES, 2)[: len(safe)]
    qa[short] = safe
    qb[short] = np.clip(safe + rng.uniform(-30.0, 30.0, size=safe.shape), lo, hi)
    touch = _clearances(b, qa, qb, np.linspace(0.0, 1.0, COARSE)) <= TOUCHING
    hidden = np.flatnonzero(touch[:, 1:-1].any(axis=1) & ~touch[:, 0] & ~touch[:, -1])[: PATHS // 4]
    rest = np.setdiff1d(np.arange(CANDIDATES), hidden)[: PATHS - len(hidden)]
    counts = np.concatenate([np.full(len(hidden), 2), np.where(np.arange(len(rest)) % 4 < 2, 3, WAYPOINTS)])
    pick = np.concatenate([hidden, rest])
    return qa[pick], qb[pick], counts


def _clearances(b: Body, qa: Array, qb: Array, s: Array) -> Array:
    """Clearance (paths, len(s)) at the postures qa + s (qb − qa) of each path."""
    q = qa[:, None] + s[None, :, None] * (qb - qa)[:, None]
    return np.asarray(b.clearance(q.reshape(-1, b.n_joints)), dtype=float).reshape(len(qa), len(s))


def check_continuous(check: Checker, b: Body, rng: np.random.Generator) -> None:
    """The certified checks against dense sampling, on the paths of :func:`random_paths`
    (NaN-padded to :data:`WAYPOINTS` postures), each sampled at :data:`DENSE` postures:
    polyline_check reports contact no later than the first sampled contact, thick contact
    wherever a sample comes within thickness and a smallest clearance no larger than its
    waypoints' own; segment_clear(qa, qb) is False wherever a sample touches."""
    qa, qb, counts = random_paths(b, rng)
    n = len(qa)
    t = np.linspace(0.0, 1.0, DENSE)
    c = _clearances(b, qa, qb, t)
    traj = np.full((n, WAYPOINTS, b.n_joints), np.nan)
    tw = [np.linspace(0.0, 1.0, k) for k in counts]
    for i, s in enumerate(tw):
        traj[i, : len(s)] = qa[i] + s[:, None] * (qb[i] - qa[i])
    result = check.call("polyline_check(traj, lengths)", b.polyline_check, traj, counts)
    smallest = check.shape("polyline_check's clearance", result[0], (n,))
    first = check.shape("polyline_check's first contact", result[1], (n,))
    thick = check.shape("polyline_check's thick contact", result[2], (n,))
    whole = check.shape("segment_clear(qa, qb)", check.call("segment_clear", b.segment_clear, qa, qb), (n,))
    for i in range(n):
        touch = np.flatnonzero(c[i] <= TOUCHING)
        where = f"path {i} from {np.round(qa[i], 1).tolist()} to {np.round(qb[i], 1).tolist()} ({counts[i]} waypoints)"
        if len(touch):
            at = t[touch[0]]
            check.expect(
                first[i] >= 0,
                f"polyline_check misses contact: dense samples touch at s={at:.3f} of {where}, it reports none",
            )
            begins = tw[i][max(int(first[i]) - 1, 0)]
            check.expect(
                begins <= at + 1e-12,
                f"polyline_check reports contact late: at waypoint {first[i]} (the step from s={begins:.3f}), "
                f"but dense samples touch at s={at:.3f} of {where}",
            )
            check.expect(not whole[i], f"segment_clear calls {where} clear, but dense samples touch at s={at:.3f}")
        thin = np.flatnonzero(c[i] < b.thickness)
        if len(thin) and not thick[i]:
            check.expect(
                False,
                f"polyline_check reports no thick contact, but dense samples come within thickness "
                f"({c[i, thin[0]]:.3g} < {b.thickness:.3g}) at s={t[thin[0]]:.3f} of {where}",
            )
        if first[i] < 0:
            ends = np.asarray(b.clearance(traj[i, : counts[i]]), dtype=float).min()
            check.expect(
                0 <= smallest[i] <= ends + 1e-9,
                f"polyline_check's smallest clearance {smallest[i]:.3g} of {where} must lie in 0…{ends:.3g} "
                "(the smallest at its waypoints)",
            )


def check_step(check: Checker, b: Body, safe: Array, rng: np.random.Generator) -> None:
    """A :class:`~callosum.framework.contracts.DynamicBody`'s ``step``: postures (n,
    n_joints), finite, and a zero output leaves the posture as it is."""
    step = getattr(b, "step", None)
    if step is None:
        return
    check.expect(callable(step), f"step must be a method step(q, out, eta), got {step!r}")
    n, j = safe.shape
    moved = check.shape(
        "step(q (4, n_joints), out, eta)",
        check.call("step(q, out, eta)", step, safe, rng.normal(0.0, 1.0, size=(n, j)), 1.0),
        (n, j),
    )
    check.expect(np.isfinite(moved).all(), "step gives non-finite postures")
    still = check.shape(
        "step(q, zeros, eta)", check.call("step(q, zeros, eta)", step, safe, np.zeros((n, j)), 1.0), (n, j)
    )
    check.expect(
        np.allclose(still, safe, rtol=0.0, atol=1e-9), "step(q, zeros, eta) moves the posture: zero output must hold it"
    )


def check_params_hash(check: Checker, comp: Component, b: Body, params: Mapping[str, Any]) -> None:
    """``params_hash()``: a non-empty str, the same for two builds of one config, and
    another for a config with one numeric field changed (``thickness`` when there is
    one, else the first numeric field whose change validates)."""
    digest = check.call("params_hash()", b.params_hash)
    check.expect(isinstance(digest, str) and digest, f"params_hash() must give a non-empty str, got {digest!r}")
    again = comp.build(dict(params)).params_hash()
    check.expect(digest == again, "params_hash() differs between two builds of one config")
    for field, value, old in _numeric_changes(b.config):
        try:
            other = comp.build({**params, field: value})
        except Exception:  # the change does not validate (a bound, a cross-field rule): try the next
            continue
        changed = check.call("params_hash()", other.params_hash)
        check.expect(
            changed != digest,
            f"params_hash() is the same with {field}={value!r} as with {field}={old!r}: it must change with the config",
        )
        return


def _numeric_changes(config: Any) -> Iterator[tuple[str, float | int, float | int]]:
    """(field, changed value, value) candidates of a config model's numeric fields."""
    if not isinstance(config, BaseModel):
        return
    names = sorted(type(config).model_fields, key=lambda name: name != "thickness")
    for name in names:
        value = getattr(config, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if isinstance(value, int):
            candidates: tuple[float | int, ...] = (value + 1, value - 1)
        else:
            candidates = (value * 1.1, value * 0.9) if value else (0.5, -0.5)
        for changed in candidates:
            yield name, changed, value


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)

"""Building probe trials as task problems: hand targets (any task that can state one),
somatotopic targets, and start postures on a workspace grid.

Problems are made from a template of the task's own problems (the run's evaluation
stream), so every array a task expects is there; only start and target change. Shapes
follow the body: postures (n, n_joints), tip targets (n, n_effectors, 2) in the order of
``body.effectors``; a "hand" is an effector's tip and a "side" its index there.
"""

from __future__ import annotations

from typing import Mapping, Sequence, TYPE_CHECKING, cast

import numpy as np

from callosum.framework.contracts import as_problems
from callosum.framework.effectors import joint_mask
from callosum.framework.probes.record import tips_of
from callosum.plugins.tasks.sampling import HardSamplerConfig, sample_safe_postures

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Problems, Task


def states_hand_targets(task: Task) -> bool:
    """Visual-target tasks take hand targets directly, posture-to-posture through IK."""
    keys = getattr(task, "problem_keys", ())
    return "targets" in keys or "goal" in keys


def states_touch_targets(task: Task) -> bool:
    return "target_pos" in getattr(task, "problem_keys", ())


def _template(task: Task, body: Body, n: int) -> dict[str, np.ndarray]:
    keys = getattr(task, "problem_keys", ())
    j, e = body.n_joints, len(body.effectors)
    out = {"start": np.zeros((n, j)), "hold": np.zeros(n, dtype=np.int64)}
    if "targets" in keys:
        out |= {"targets": np.full((n, e, 2), np.nan), "target_mask": np.zeros((n, e), dtype=bool)}
    if "target_pos" in keys:
        out["target_pos"] = np.full(n, np.nan)
    if "goal" in keys:
        out["goal"] = np.zeros((n, j))
    return out


def hand_problems(
    task: Task, body: Body, start: np.ndarray, targets: np.ndarray
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Problems moving each hand to ``targets`` (n, n_effectors, 2; NaN rows = that
    effector has no target and holds still), and which rows are feasible (every present
    target within reach and the joint limits). Posture-to-posture gets the targets' IK
    as its goal (a redundant limb's by the body's own rule), the other joints at the start."""
    start = np.asarray(start, dtype=float)
    mask = np.isfinite(targets).all(-1)
    q, valid = body.hand_ik(np.where(mask[..., None], targets, 0.0))
    feasible = (valid | ~mask).all(-1)
    out = _template(task, body, len(start)) | {"start": start}
    if "targets" in out:
        out |= {"targets": np.where(mask[..., None], targets, np.nan), "target_mask": mask}
    if "goal" in out:
        out["goal"] = np.where(joint_mask(body, mask), q, start)
    return out, feasible


def touch_problems(task: Task, body: Body, start: np.ndarray, target_pos: np.ndarray) -> dict[str, np.ndarray]:
    """Problems touching arc positions ``target_pos`` from ``start``."""
    return _template(task, body, len(start)) | {
        "start": np.asarray(start, dtype=float),
        "target_pos": np.asarray(target_pos, dtype=float),
    }


def resting_problems(task: Task, body: Body, start: np.ndarray) -> Problems:
    """The network at ``start`` with no target shown (posture fields, fixed points)."""
    return task.withheld(as_problems(_template(task, body, len(start)) | {"start": np.asarray(start, dtype=float)}))


def hands(body: Body, q: np.ndarray) -> np.ndarray:
    """Every effector's tip (n, n_effectors, 2) of postures (n, n_joints)."""
    return tips_of(body, q)


def hand_box(body: Body, rng: np.random.Generator, side: int, lo: float = 15.0, hi: float = 85.0) -> np.ndarray:
    """The central region (percentiles ``lo``…``hi`` per axis) of where hand ``side``
    (an effector index) is in random-but-hard safe postures: ((x0, x1), (y0, y1))."""
    q = sample_safe_postures(body, 2000, rng, HardSamplerConfig())
    tip = hands(body, q)[:, side]
    return np.percentile(tip, [lo, hi], axis=0).T


def grid_points(box: np.ndarray, n: int) -> np.ndarray:
    """(n·n, 2) points of an n × n grid over ``box`` (x inner)."""
    gx, gy = np.linspace(box[0][0], box[0][1], n), np.linspace(box[1][0], box[1][1], n)
    x, y = np.meshgrid(gx, gy)
    return np.stack([x.ravel(), y.ravel()], -1)


def mirrored_starts(body: Body, left_hand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Postures of a two-effector body with the first hand at ``left_hand`` (m, 2) and
    the second at its mirror image about the vertical line x = ``length``/2 (the two-arm
    body's midline); and which are valid and safe."""
    if len(body.effectors) != 2:
        raise ValueError(f"mirrored starts need a body with two effectors, not {len(body.effectors)}")
    length = body.length
    tips = np.stack([left_hand, np.stack([length - left_hand[:, 0], left_hand[:, 1]], -1)], 1)
    q, valid = body.hand_ik(tips)
    ok = cast(np.ndarray, valid.all(-1))  # an array: (m, 2) reduced along its last axis
    ok[ok] &= body.classify(q[ok]) == 0
    return q, ok


def one_hand_postures(body: Body, side: int, points: np.ndarray, other: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Postures with hand ``side`` (an effector index) at ``points`` (m, 2), its joints
    by ``body.hand_ik`` (a redundant limb: the posture the body's rule picks), every other
    joint at ``other`` (n_joints,); and which are valid and safe."""
    tips = np.zeros((len(points), len(body.effectors), 2))
    tips[:, side] = points
    q, valid = body.hand_ik(tips)
    joints = set(body.effectors[side].joints)
    rest = [j for j in range(body.n_joints) if j not in joints]
    q[:, rest] = np.asarray(other, dtype=float)[rest]
    ok = valid[:, side].copy()
    ok[ok] &= body.classify(q[ok]) == 0
    return q, ok


def jittered(start: np.ndarray, repeats: int, jitter: float, rng: np.random.Generator) -> np.ndarray:
    """``start`` (..., n_joints) repeated on a new last-but-one axis (..., repeats, n_joints), each copy
    moved by N(0, jitter²) degrees per joint (trial variability; the first copy too)."""
    out = np.repeat(np.asarray(start, dtype=float)[..., None, :], repeats, axis=-2)
    return out + rng.normal(0.0, jitter, size=out.shape) if jitter else out


def stack(problems: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([p[k] for p in problems]) for k in problems[0]}

"""The contract checks of bodies, tasks, planners and executors (what
:func:`callosum.framework.testing.check_component` runs per kind): every member called on
small inputs, the first thing missing or wrong a :class:`ContractError`.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from callosum.framework.contracts import PROBLEM_FIELDS, Body, HoldingTask, Problems, SubsetTask, Task
from callosum.framework.testing_base import Checker, built, safe_postures

GRID = 4  # cells per joint of the grids a body check labels (4^n_joints cells)


def check_body(check: Checker, b: Body, body: str, task: str) -> None:
    """Geometry on random postures, continuous checks, IK round trips and grids."""
    rng = np.random.default_rng(0)
    j, (lo, hi) = b.n_joints, b.joint_limits
    check.expect(isinstance(j, int) and j > 0, f"n_joints must be a positive int, got {j!r}")
    check.expect(lo < hi, f"joint_limits must be (lo, hi) with lo < hi, got {b.joint_limits!r}")
    check.expect(b.length > 0 and b.thickness > 0, "length and thickness must be positive")
    safe, _ = safe_postures(check, b, 4, rng)
    q = rng.uniform(lo, hi, size=(64, j))
    codes = b.classify(q)
    clear = check.shape("clearance(q (64, n_joints))", check.call("clearance(q)", b.clearance, q), (64,))
    check.expect((clear >= 0).all(), "clearance must be ≥ 0")
    check.expect((clear[codes == 0] >= b.thickness).all(), "a safe posture has clearance below thickness")
    check.expect((clear[codes == 2] <= 1e-9).all(), "a colliding posture has clearance above 0")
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
    sides = {side: set(units) for side, units in b.side_joints.items()}
    check.expect(
        set(sides) == {"left", "right"}
        and not (sides["left"] & sides["right"])
        and sides["left"] | sides["right"] <= set(range(j)),
        f"side_joints must split the joints into 'left' and 'right', got {dict(b.side_joints)}",
    )
    tips = points[:, [0, -1]]
    q_ik, valid = check.call("hand_ik(tips)", b.hand_ik, tips)
    check.shape("hand_ik postures", q_ik, (4, j))
    check.shape("hand_ik validity", valid, (4, 2))
    check.expect(np.all(valid), "hand_ik calls the hand tips of safe postures inside the limits invalid")
    check.expect(
        np.allclose(b.forward(q_ik)[:, [0, -1]], tips, atol=1e-6),
        "hand_ik's postures do not put the hands (first and last points of forward) on the tips",
    )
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
        bits.ndim == 2 and bits.shape[0] == labels.size and bits.shape[1] >= 1 and bits.dtype == np.uint64,
        f"touch_bits(labels) must be (cells, words) uint64 with cells = {labels.size}, got {bits.shape} {bits.dtype}",
    )


def _same(a: Mapping[str, Any], b: Mapping[str, Any], keys: Any) -> bool:
    return all(
        np.array_equal(np.asarray(a[k]), np.asarray(b[k]), equal_nan=np.asarray(a[k]).dtype.kind == "f") for k in keys
    )


def check_task(check: Checker, t: Task, body: str, task: str) -> None:
    """Sampling, problems files, goals, the goal test, input codes and the optional parts."""
    b: Body = built("body", body)
    n, j = 6, b.n_joints
    p = check.call("sample(body, 6, rng)", t.sample, b, n, np.random.default_rng(0))
    check.expect("start" in p, "sample's problems lack 'start'")
    check.expect(_same(p, t.sample(b, n, np.random.default_rng(0)), p), "sample differs for the same rng seed")
    for key, value in p.items():
        check.expect(len(value) == n, f"sample(n=6): array {key!r} has {len(value)} rows")
        if key in PROBLEM_FIELDS:
            tail = tuple(j if d == "n_joints" else int(d) for d in PROBLEM_FIELDS[key])
            check.shape(f"problems[{key!r}]", value, (n, *tail))
    check.expect((b.classify(p["start"]) < 2).all(), "sample gives colliding or out-of-bounds start postures")
    keys = tuple(t.problem_keys)
    check.expect(
        "start" in keys and set(keys) <= set(p), f"problem_keys {keys} must hold 'start' and name sampled arrays"
    )
    loaded = check.call("load_problems(arrays)", t.load_problems, {k: p[k] for k in keys})
    check.expect(_same(loaded, p, keys), "load_problems does not give back the arrays of problem_keys")
    goal = check.shape("goal_postures(body, problems)", check.call("goal_postures", t.goal_postures, b, p), (n, j))
    finite = np.asarray(np.isfinite(goal).all(axis=1))
    q = np.stack([p["start"], np.where(finite[:, None], goal, p["start"])], axis=1)
    for strict in (False, True):
        hit = check.shape(
            f"reached(body, q (6, 2, n_joints), problems, strict={strict})",
            check.call("reached", t.reached, b, q, p, strict=strict),
            (n, 2),
        )
        check.expect(hit.dtype == bool, f"reached must give bools, got {hit.dtype}")
        check.expect(hit[finite, 1].all(), f"reached(strict={strict}) is False at a posture from goal_postures")
    hidden = check.call("withheld(problems)", t.withheld, p)
    check.expect(
        set(p) <= set(hidden) and all(len(v) == n for v in hidden.values()),
        "withheld must keep every problem array, n rows each",
    )
    x = check.shape(
        "encode(body, q (6, n_joints), problems)", check.call("encode", t.encode, b, p["start"], p), (n, t.n_inputs)
    )
    check.expect(np.isfinite(x).all(), "encode gives non-finite inputs")
    steps = check.shape("encode(body, q (6, 2, n_joints), …)", t.encode(b, q, p), (n, 2, t.n_inputs))
    check.expect(np.allclose(steps[:, 0], x), "encode of q (n, T, joints) disagrees with encode of its first step")
    check.expect(not np.allclose(t.encode(b, p["start"], hidden), x), "withheld problems encode like the shown ones")
    units = {side: set(u) for side, u in t.input_sides.items()}
    check.expect(
        set(units) == {"left", "right"} and units["left"] | units["right"] <= set(range(t.n_inputs)),
        f"input_sides must map 'left' and 'right' to input units < n_inputs, got {dict(t.input_sides)}",
    )
    if isinstance(t, HoldingTask):
        held = check.shape("holding(body, q, problems)", check.call("holding", t.holding, b, q, p), (n, 2))
        check.expect(held[:, 0].all(), "holding is False at the start posture itself")
    if isinstance(t, SubsetTask):
        for name, rule in t.subsets.items():
            check.shape(f"subsets[{name!r}](problems)", check.call(f"subsets[{name!r}]", rule, p), (n,))


def check_planner(check: Checker, planner: Any, body: str, task: str) -> None:
    """Three problems planned: padded postures from each start, lengths, progress."""
    from callosum.framework.drive.trajectories import Trajectories

    b, t = built("body", body), built("task", task)
    n = 3
    p: Problems = t.sample(b, n, np.random.default_rng(1))
    told: list[int] = []
    param = inspect.signature(planner.plan).parameters.get("progress")
    check.expect(param is not None and param.default is None, "plan must take progress=None")
    traj = check.call("plan(body, task, problems)", planner.plan, b, t, p, progress=told.append)
    check.expect(
        isinstance(traj, Trajectories),
        f"plan must return callosum.api.Trajectories, got {type(traj)}",
    )
    check.expect(
        traj.postures.ndim == 3 and traj.postures.shape[0] == n and traj.postures.shape[2] == b.n_joints,
        f"postures must be (3, T, n_joints), got {traj.postures.shape}",
    )
    width = traj.postures.shape[1]
    check.shape("lengths", traj.lengths, (n,))
    check.expect(((traj.lengths >= 1) & (traj.lengths <= width)).all(), f"lengths must lie in 1…T, got {traj.lengths}")
    check.expect(np.allclose(traj.postures[:, 0], p["start"]), "trajectories must begin at the start postures")
    valid = np.arange(width)[None, :] < traj.lengths[:, None]
    check.expect(
        np.isfinite(traj.postures[valid]).all() and np.isnan(traj.postures[~valid]).all(),
        "postures must be finite up to each length and NaN after it",
    )
    if traj.targets is not None:
        check.shape("targets", traj.targets, traj.postures.shape)
    check.expect(sum(told) == n, f"progress was told of {sum(told)} problems, not {n}")


def check_executor(check: Checker, executor: Any, body: str, task: str) -> None:
    """``math.sqrt`` over a lazy iterator of 4, 9 and -1 (which raises)."""
    items = (x for x in (4.0, 9.0, -1.0))
    done = list(check.call("map(fn, items)", lambda: list(executor.map(math.sqrt, items))))
    check.expect(sorted(item for item, _ in done) == [-1.0, 4.0, 9.0], f"map must yield each item once, got {done}")
    result = dict(done)
    check.expect(result[4.0] == 2.0 and result[9.0] == 3.0, f"map's results are wrong: {result}")
    check.expect(isinstance(result[-1.0], ValueError), f"a failing item must yield its exception, got {result[-1.0]!r}")

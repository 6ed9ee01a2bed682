"""The contract checks of tasks, planners and executors (what
:func:`callosum.framework.testing.check_component` runs per kind): every member called on
small inputs, the first thing missing or wrong a :class:`ContractError`. Bodies are
checked in :mod:`.testing_body`.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from callosum.framework.contracts import PROBLEM_FIELDS, Body, HoldingTask, Problems, SubsetTask, Task, field_shape
from callosum.framework.testing_base import Checker, built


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
            check.shape(f"problems[{key!r}]", value, (n, *field_shape(key, b)))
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
    effectors = {e.name for e in b.effectors}
    check.expect(
        set(units) <= effectors and all(u <= set(range(t.n_inputs)) for u in units.values()),
        f"input_sides must map effector names ({', '.join(sorted(effectors))}) to input units < n_inputs, "
        f"got {dict(t.input_sides)}",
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

    b = built("body", body)
    t = built("task", task, b)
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

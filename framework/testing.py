"""Contract checks for plugin authors, in the spirit of pytest's ``pytester``.

:func:`check_component` builds a component from its default config (or ``params``) and
calls every member of its contract (:mod:`callosum.framework.contracts`) on small inputs; the
first thing missing or wrong raises :class:`ContractError` (an ``AssertionError``) that
names the component, the member and what was expected. In a test::

    def test_my_body(callosum_checker):
        callosum_checker("body", "my-body")

The ``callosum_checker`` fixture is registered with pytest through callosum's ``pytest11``
entry point, so any project with callosum installed has it. pytest itself is optional:
without it this module imports and :func:`check_component` works; only the fixture is
missing. Plugin authors import both names from :mod:`callosum.api`.

What is exercised per kind: a body's geometry on random postures and a 4-per-joint grid;
a task on 6 problems of the chosen body; a planner on 3 problems of the chosen task; an
architecture by stepping, running, lesioning and reloading an untrained network (and
comparing its ``block_names()``, if it has them, with the network's blocks), and every
optional capability (:data:`~callosum.framework.contracts.CAPABILITIES`) the network
has, or has some members of: ``run`` against ``step``, ``matrices()`` against two
steps, the auxiliary targets and loss on a few postures; a
probe's ``unfit`` on every built-in task × architecture (``run`` needs a trained network:
exercise it with ``callosum probe``); an executor by mapping ``math.sqrt`` over a lazy
iterator with one failing item.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from callosum.framework.components import Component, Kind
from callosum.framework.contracts import (
    CAPABILITIES,
    CONTRACTS,
    MATRIX_KEYS,
    PROBLEM_FIELDS,
    Array,
    Body,
    HoldingTask,
    NamedBlocksBuilder,
    Problems,
    SubsetTask,
    Task,
    has_capability,
    members,
    missing,
    missing_capability,
)
from callosum.framework.plugins import registry

GRID = 4  # cells per joint of the grids a body check labels (4^n_joints cells)


class ContractError(AssertionError):
    """A component breaks its contract; the message says which member and how."""


class _Checker:
    """Assertions and guarded calls that prefix every message with the component."""

    def __init__(self, kind: Kind, name: str) -> None:
        self.what = f"{kind} {name!r}"

    def expect(self, ok: Any, message: str) -> None:
        if not bool(ok):
            raise ContractError(f"{self.what}: {message}")

    def call(self, label: str, fn: Callable[..., Any], *args: Any, **kw: Any) -> Any:
        """``fn(*args)``; an exception becomes a ContractError naming the call."""
        try:
            return fn(*args, **kw)
        except ContractError:
            raise
        except Exception as exc:
            raise ContractError(f"{self.what}: {label} raised {type(exc).__name__}: {exc}") from exc

    def shape(self, label: str, value: Any, shape: tuple[int, ...]) -> Array:
        array = np.asarray(value)
        self.expect(array.shape == shape, f"{label} must have shape {shape}, got {array.shape}")
        return array


def check_component(
    kind: Kind,
    component: str | Component,
    params: Mapping[str, Any] | None = None,
    *,
    body: str = "two-arm-planar",
    task: str = "posture-to-posture",
) -> Any:
    """Build ``component`` (a registered name or a :class:`Component`) and exercise its
    contract; tasks, planners and architectures run on the registered ``body`` and
    planners, architectures on ``task``. Returns the built object."""
    comp = registry().get(kind, component) if isinstance(component, str) else component
    check = _Checker(kind, comp.name)
    built = check.call("building it from its config", comp.build, dict(params or {}))
    contract = CONTRACTS[kind]
    lacking = missing(built, contract)
    check.expect(not lacking, f"lacks {', '.join(lacking)} (callosum.api.{contract.__name__})")
    if kind == "body":
        again = comp.build(dict(params or {}))
        check.expect(
            built.params_hash() == again.params_hash(), "params_hash() differs between two builds of one config"
        )
    KIND_CHECKS[kind](check, built, body, task)
    return built


def _built(kind: Kind, name: str) -> Any:
    return registry().get(kind, name).build()


def _safe_postures(check: _Checker, body: Body, k: int, rng: np.random.Generator) -> tuple[Array, Array]:
    """``k`` safe postures from uniform draws within the limits, and all the draws' codes."""
    lo, hi = body.joint_limits
    q = rng.uniform(lo, hi, size=(512, body.n_joints))
    codes = check.shape("classify(q (512, n_joints))", check.call("classify(q)", body.classify, q), (512,))
    check.expect(set(np.unique(codes)) <= {0, 1, 2, 3}, f"classify codes must be 0–3, got {np.unique(codes)}")
    safe = q[codes == 0]
    check.expect(len(safe) >= k, f"only {len(safe)} of 512 uniform postures classify as safe (0)")
    return safe[:k], codes


def check_body(check: _Checker, b: Body, body: str, task: str) -> None:
    """Geometry on random postures, continuous checks, IK round trips and grids."""
    rng = np.random.default_rng(0)
    j, (lo, hi) = b.n_joints, b.joint_limits
    check.expect(isinstance(j, int) and j > 0, f"n_joints must be a positive int, got {j!r}")
    check.expect(lo < hi, f"joint_limits must be (lo, hi) with lo < hi, got {b.joint_limits!r}")
    check.expect(b.length > 0 and b.thickness > 0, "length and thickness must be positive")
    safe, _ = _safe_postures(check, b, 4, rng)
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


def check_task(check: _Checker, t: Task, body: str, task: str) -> None:
    """Sampling, problems files, goals, the goal test, input codes and the optional parts."""
    b: Body = _built("body", body)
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


def check_planner(check: _Checker, planner: Any, body: str, task: str) -> None:
    """Three problems planned: padded postures from each start, lengths, progress."""
    from callosum.framework.drive.trajectories import Trajectories

    b, t = _built("body", body), _built("task", task)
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


def check_architecture(check: _Checker, builder: Any, body: str, task: str) -> None:
    """An untrained network stepped, run, differentiated, reloaded and lesioned."""
    import torch

    from callosum.framework.learn.networks import Network

    b, t = _built("body", body), _built("task", task)
    n_in, n_out, batch = t.n_inputs, b.n_joints, 5
    net = check.call("build(n_inputs, n_outputs, task, 2.0)", builder.build, n_in, n_out, t, 2.0)
    check.expect(
        isinstance(net, Network),
        f"build must return a callosum.api.Network subclass, got {type(net)}",
    )
    recurrent = bool(getattr(builder, "recurrent", False))
    check.expect(
        bool(net.recurrent) == recurrent, f"builder.recurrent is {recurrent} but network.recurrent is {net.recurrent}"
    )
    check.expect(
        len(net.blocks) and all(name.count("->") == 1 for name in net.blocks), "blocks must be named 'source->target'"
    )
    if isinstance(builder, NamedBlocksBuilder):
        named = list(check.call("block_names()", builder.block_names))
        check.expect(
            named == list(net.blocks),
            f"block_names() gives {named}, but the built network's blocks are {list(net.blocks)}",
        )
    x = torch.randn(batch, n_in)
    out, _, hidden = check.call("step(x, initial_state(B))", net.step, x, net.initial_state(batch))
    check.expect(
        tuple(out.shape) == (batch, n_out),
        f"step output must be (B, n_outputs) = {(batch, n_out)}, got {tuple(out.shape)}",
    )
    check.expect(
        hidden and all(tuple(h.shape[:1]) == (batch,) and h.ndim == 2 for h in hidden.values()),
        "step's hidden activity must be a non-empty {layer: (B, units)}",
    )
    check.expect(torch.allclose(net.degrees(out), out * 2.0), "degrees(out) must scale by output_scale")
    out.pow(2).sum().backward()
    check.expect(
        any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.parameters()),
        "no parameter gets a gradient from the output",
    )
    for name, cap in CAPABILITIES.items():  # a capability comes whole or not at all
        reason = missing_capability(net, name)
        some = [m for m in members(cap.protocol) if getattr(net, m, None) is not None]
        check.expect(not (some and reason), f"has {', '.join(some)} of capability {name!r}, but {reason}")
    if recurrent:
        reason = missing_capability(net, "run")
        check.expect(reason is None, f"a recurrent builder's network must provide run(x, h): {reason}")
        xs = torch.randn(3, batch, n_in)
        outs, hs = check.call("run(x (T, B, n_inputs), h)", net.run, xs, net.initial_state(batch))
        check.expect(
            tuple(outs.shape) == (3, batch, n_out) and hs.shape[:2] == (3, batch),
            f"run must give outputs (T, B, n_outputs) and activity (T, B, units), got {tuple(outs.shape)}",
        )
        first = net.step(xs[0], net.initial_state(batch))[0]
        check.expect(torch.allclose(outs[0], first, atol=1e-5), "run's first step disagrees with step")
    if has_capability(net, "matrices"):
        check_matrices(check, net, n_in, n_out)
    if has_capability(net, "auxiliary"):
        check_auxiliary(check, net, b, n_in)
    with torch.no_grad():
        fresh = builder.build(n_in, n_out, t, 2.0)
        check.call("load_state_dict(state_dict())", fresh.load_state_dict, net.state_dict())
        check.expect(torch.allclose(fresh.step(x, fresh.initial_state(batch))[0], out), "a reloaded network differs")
    check.expect(net.n_parameters() > 0, "n_parameters() must be positive")
    name = next(iter(net.blocks))
    zeroed = check.call(f"lesion({name!r})", net.lesion, name)
    check.expect(
        zeroed == net.blocks[name].weight.numel() and not net.blocks[name].weight.any(),
        f"lesion({name!r}) must zero the whole block",
    )


def check_matrices(check: _Checker, net: Any, n_in: int, n_out: int) -> None:
    """Capability ``matrices``: the keys and shapes of ``matrices()``, and two steps of the
    network against the logistic recurrence they describe."""
    import torch

    batch = 3
    with torch.no_grad():
        m = check.call("matrices()", net.matrices)
        check.expect(
            isinstance(m, Mapping) and set(MATRIX_KEYS) <= set(m),
            f"matrices() must give a mapping with {', '.join(MATRIX_KEYS)}",
        )
        x1, x2 = torch.randn(batch, n_in), torch.randn(batch, n_in)
        _, state, layers = net.step(x1, net.initial_state(batch))
        out, _, after = net.step(x2, state)
        h, h2 = torch.cat(list(layers.values()), -1), torch.cat(list(after.values()), -1)
        units = h.shape[-1]
        want = {
            "w_in": (units, n_in),
            "w_rec": (units, units),
            "b_hidden": (units,),
            "w_out": (n_out, units),
            "b_out": (n_out,),
        } | ({} if m["w_comm"] is None else {"w_comm": (units, units)})
        for key, shape in want.items():
            got = tuple(m[key].shape)
            check.expect(got == shape, f"matrices()[{key!r}] must be {shape} (units: step's layers), got {got}")
        w = m["w_rec"] if m["w_comm"] is None else m["w_rec"] + m["w_comm"]
        recur = torch.sigmoid(m["b_hidden"] + x2 @ m["w_in"].T + h @ w.T)
        check.expect(
            torch.allclose(h2, recur, atol=1e-5),
            "matrices() disagree with step: the activity after a step must be "
            "σ(b_hidden + w_in·x + (w_rec + w_comm)·h) of the activity h before it",
        )
        check.expect(
            torch.allclose(out, h2 @ m["w_out"].T + m["b_out"], atol=1e-5),
            "matrices() disagree with step: the output must be w_out·h + b_out of the step's activity",
        )


def check_auxiliary(check: _Checker, net: Any, body: Body, n_in: int) -> None:
    """Capability ``auxiliary``: target rows for a few safe postures, and a scalar loss."""
    import torch

    postures, _ = _safe_postures(check, body, 4, np.random.default_rng(2))
    targets = check.call("auxiliary_targets(body, postures)", net.auxiliary_targets, body, postures)
    if targets is None:
        return
    rows = np.asarray(targets, dtype=np.float32)
    check.expect(
        rows.ndim == 2 and len(rows) == len(postures),
        f"auxiliary_targets(body, postures (4, n_joints)) must give rows (4, k) or None, got {rows.shape}",
    )
    loss = check.call(
        "auxiliary_loss(x, targets)", net.auxiliary_loss, torch.randn(len(rows), n_in), torch.from_numpy(rows)
    )
    check.expect(
        isinstance(loss, torch.Tensor) and loss.ndim == 0 and bool(torch.isfinite(loss)),
        f"auxiliary_loss must give a finite scalar tensor, got {loss!r}",
    )


def check_probe(check: _Checker, probe: Any, body: str, task: str) -> None:
    """``unfit`` on every built-in task × architecture: None or a reason, and fit somewhere."""
    from callosum.framework.probes import RunShape

    reg, b = registry(), _built("body", body)
    fits, reasons = 0, []
    for task_name in reg.names("task"):
        t = _built("task", task_name)
        for arch in reg.names("architecture"):
            net = _built("architecture", arch).build(t.n_inputs, b.n_joints, t, 1.0)
            reason = check.call(f"unfit(shape of {task_name} × {arch})", probe.unfit, RunShape(t, net))
            check.expect(
                reason is None or (isinstance(reason, str) and reason),
                f"unfit must return None or a non-empty reason, got {reason!r}",
            )
            fits += reason is None
            reasons.append(f"{task_name} × {arch}: {reason}")
    check.expect(fits, f"with this config unfit rules out every built-in task × architecture ({reasons[0]} …)")
    check.expect(len(inspect.signature(probe.run).parameters) == 1, "run must take one argument, the ProbeContext")


def check_executor(check: _Checker, executor: Any, body: str, task: str) -> None:
    """``math.sqrt`` over a lazy iterator of 4, 9 and -1 (which raises)."""
    items = (x for x in (4.0, 9.0, -1.0))
    done = list(check.call("map(fn, items)", lambda: list(executor.map(math.sqrt, items))))
    check.expect(sorted(item for item, _ in done) == [-1.0, 4.0, 9.0], f"map must yield each item once, got {done}")
    result = dict(done)
    check.expect(result[4.0] == 2.0 and result[9.0] == 3.0, f"map's results are wrong: {result}")
    check.expect(isinstance(result[-1.0], ValueError), f"a failing item must yield its exception, got {result[-1.0]!r}")


KIND_CHECKS: dict[Kind, Callable[[_Checker, Any, str, str], None]] = {
    "body": check_body,
    "task": check_task,
    "planner": check_planner,
    "architecture": check_architecture,
    "probe": check_probe,
    "executor": check_executor,
}


try:
    import pytest
except ImportError:  # a plain install: check_component works, only the fixture needs pytest
    pass
else:

    @pytest.fixture
    def callosum_checker() -> Callable[..., Any]:
        """:func:`check_component`, as a fixture for plugin authors' tests."""
        return check_component

"""The generic NF1 planner (``plugins/planners/nf1_grid.py``): known answers on a body of
shell obstacles in joint space (exact, certified geometry in closed form, any number of
joints), the two-arm body's own plans reproduced exactly through its public interface,
``nf1``'s dispatch, and the planar-chain bodies where they are installed."""

from __future__ import annotations

import hashlib
import json
import time
from types import SimpleNamespace

import numpy as np
import pytest

from callosum.api import Effector
from callosum.plugins.planners import nf1_grid as G
from callosum.plugins.two_arm_planar.planners import nf1_kernels as K
from callosum.plugins.two_arm_planar.planners.nf1 import NF1Config, NF1Planner
from callosum.plugins.two_arm_planar.planners.straight_line import StraightLineConfig, StraightLinePlanner

TOL = 1e-9


class ShellBody:
    """A point moving in joint space among shell obstacles {x : r_in ≤ |x − c| ≤ r_out}
    (balls where r_in = 0). Distances are in degrees; every check is exact: along a
    segment the distance to a centre takes every value between its minimum (the
    point–segment distance) and its maximum (at an end), so the segment's distance to a
    shell is that interval's distance to [r_in, r_out]."""

    length = 1.0
    segments = ()

    def __init__(self, n_joints, shells=(), limits=(0.0, 100.0), thickness=2.0):
        self.n_joints = n_joints
        shells = list(shells)
        self.centres = np.array([c for c, _, _ in shells], dtype=float).reshape(-1, n_joints)
        self.r_in = np.array([a for _, a, _ in shells], dtype=float)
        self.r_out = np.array([b for _, _, b in shells], dtype=float)
        self.joint_limits = limits
        self.thickness = thickness
        self.config = SimpleNamespace(sensor_radius=1.0)
        self.effectors = (Effector("point", tuple(range(n_joints)), 0, limits),)

    def params_hash(self):
        blob = json.dumps(
            [
                self.n_joints,
                self.centres.tolist(),
                self.r_in.tolist(),
                self.r_out.tolist(),
                self.joint_limits,
                self.thickness,
            ]
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def forward(self, q):
        return np.asarray(q, dtype=float)[..., None, :2]

    def in_bounds(self, q):
        lo, hi = self.joint_limits
        return np.all((q >= lo) & (q <= hi), axis=-1)

    def _between(self, qa, qb):
        """Distance (...,) of segments qa→qb (..., J) to the nearest shell (inf: none)."""
        shape = np.shape(qa)[:-1]
        qa, qb = np.reshape(qa, (-1, 1, self.n_joints)), np.reshape(qb, (-1, 1, self.n_joints))
        best = np.full(len(qa), np.inf)
        if not len(self.centres):
            return best.reshape(shape)
        for lo in range(0, len(qa), 1024):
            a, b = qa[lo : lo + 1024], qb[lo : lo + 1024]
            ab, ac = b - a, self.centres - a  # (k, 1, J), (k, S, J)
            den = (ab * ab).sum(-1)
            s = np.clip(np.divide((ac * ab).sum(-1), den, out=np.zeros(ac.shape[:2]), where=den > 0), 0, 1)
            near = np.linalg.norm(a + s[..., None] * ab - self.centres, axis=-1)
            far = np.maximum(np.linalg.norm(ac, axis=-1), np.linalg.norm(b - self.centres, axis=-1))
            gap = np.maximum(np.maximum(self.r_in - far, near - self.r_out), 0.0)
            best[lo : lo + 1024] = gap.min(axis=1)
        return best.reshape(shape)

    def clearance(self, q):
        q = np.asarray(q, dtype=float)
        return self._between(q, q)

    def classify(self, q):
        q = np.asarray(q, dtype=float)
        c = self.clearance(q)
        codes = np.where(c <= TOL, 2, np.where(c < self.thickness, 1, 0))
        return np.where(self.in_bounds(q), codes, 3).astype(np.uint8)

    def polyline_check(self, traj, lengths):
        traj, lengths = np.asarray(traj, dtype=float), np.asarray(lengths)
        valid = np.arange(traj.shape[1] - 1)[None, :] < (lengths - 1)[:, None]
        steps = np.where(valid, self._between(np.nan_to_num(traj[:, :-1]), np.nan_to_num(traj[:, 1:])), np.inf)
        start = self.clearance(traj[:, 0])
        hit = steps <= TOL
        first = np.where(hit.any(axis=1), hit.argmax(axis=1) + 1, -1)
        first = np.where(start <= TOL, 0, first)
        upto = np.arange(steps.shape[1])[None, :] < np.where(first >= 0, first, steps.shape[1])[:, None]
        smallest = np.minimum(start, np.where(upto, steps, np.inf).min(axis=1, initial=np.inf))
        return smallest, first, smallest < self.thickness

    def segment_clear(self, qa, qb):
        return self._between(np.atleast_2d(qa), np.atleast_2d(qb)) > TOL

    def cell_centres(self, resolution):
        lo, hi = self.joint_limits
        return lo + (hi - lo) / resolution * (np.arange(resolution) + 0.5)

    def grid_labels(self, resolution):
        axes = np.meshgrid(*[self.cell_centres(resolution)] * self.n_joints, indexing="ij")
        return self.classify(np.stack(axes, axis=-1))

    def hand_ik(self, tips):
        raise NotImplementedError

    def touch_bits(self, labels):
        raise NotImplementedError


class GoalTask:
    """Just what a planner reads of a posture-to-posture task."""

    def goal_postures(self, body, problems):
        return problems["goal"]


def _check(body, traj, starts, goals, status, eta=1.0):
    """Every planned trajectory: starts at its start, η-steps that head for its targets,
    ends exactly on its goal, certified collision-free and in bounds."""
    ok = status == G.OK
    first_contact = body.polyline_check(traj.postures, traj.lengths)[1]
    assert (first_contact[body.classify(starts) == 0] < 0).all()  # (a start in contact is one)
    assert (first_contact[ok] < 0).all()
    for i in np.flatnonzero(ok):
        q, p = traj.postures[i, : traj.lengths[i]], traj.targets[i, : traj.lengths[i]]
        np.testing.assert_array_equal(q[0], starts[i])
        np.testing.assert_array_equal(q[-1], goals[i])
        np.testing.assert_array_equal(p[-1], goals[i])
        assert body.in_bounds(q).all()
        assert np.all(np.linalg.norm(np.diff(q, axis=0), axis=1) <= eta + 1e-9)
        d = p[:-1] - q[:-1]
        dist = np.linalg.norm(d, axis=1, keepdims=True)
        np.testing.assert_allclose(q[1:], np.where(dist > eta, q[:-1] + eta * d / dist, p[:-1]), atol=1e-9)
    for i in np.flatnonzero(~ok & (status != G.STUCK) & (status != G.BUDGET)):  # no plan: the start alone
        assert traj.lengths[i] == 1
        np.testing.assert_array_equal(traj.postures[i, 0], starts[i])
        np.testing.assert_array_equal(traj.targets[i, 0], starts[i])


def _path_length(traj):
    steps = np.linalg.norm(np.diff(traj.postures, axis=1), axis=-1)
    return np.nansum(steps, axis=1)


def test_statuses_extend_the_two_arm_kernels():
    assert G.STATUS_NAMES[: len(K.STATUS_NAMES)] == K.STATUS_NAMES
    assert (G.OK, G.NO_GOAL_CELL, G.NO_START_CELL, G.UNREACHABLE, G.STUCK, G.BUDGET) == (
        K.OK,
        K.NO_GOAL_CELL,
        K.NO_START_CELL,
        K.UNREACHABLE,
        K.STUCK,
        K.BUDGET,
    )


@pytest.mark.parametrize("n_joints", [2, 3])
def test_empty_space_plans_are_the_straight_line(n_joints):
    body = ShellBody(n_joints)
    rng = np.random.default_rng(n_joints)
    starts, goals = rng.uniform(5, 95, (20, n_joints)), rng.uniform(5, 95, (20, n_joints))
    cfg = NF1Config(resolution=16)
    traj, status = G.plan_postures(body, starts, goals, cfg)
    assert (status == G.OK).all()
    _check(body, traj, starts, goals, status)
    line = StraightLinePlanner(StraightLineConfig()).plan(body, GoalTask(), {"start": starts, "goal": goals})
    np.testing.assert_array_equal(traj.lengths, line.lengths)
    np.testing.assert_allclose(
        np.nan_to_num(traj.postures), np.nan_to_num(line.postures[:, : traj.postures.shape[1]]), atol=1e-9
    )
    assert (traj.targets[np.isfinite(traj.targets[..., 0])] == np.repeat(goals, traj.lengths, axis=0)).all()


def test_plans_go_around_an_obstacle():
    body = ShellBody(2, [((50, 50), 0, 20)])
    starts = np.array([[50.0, 10.0], [20.0, 20.0], [10.0, 50.0]])
    goals = np.array([[50.0, 90.0], [80.0, 80.0], [90.0, 52.0]])
    traj, status = G.plan_postures(body, starts, goals, NF1Config())
    assert (status == G.OK).all()
    _check(body, traj, starts, goals, status)
    straight = StraightLinePlanner(StraightLineConfig()).plan(body, GoalTask(), {"start": starts, "goal": goals})
    assert (body.polyline_check(straight.postures, straight.lengths)[1] > 0).all()  # the line goes through it
    clearance = body.clearance(traj.postures[np.isfinite(traj.postures[..., 0])])
    assert clearance.min() > 0
    # around the disc: the two tangents and the arc between them (90.2, 94.5, 90.2 degrees)
    # and not much more (the safe cells' margin, the grid)
    around = np.array([90.2, 94.5, 90.2])
    assert (_path_length(traj) > around - 0.5).all()
    assert (_path_length(traj) < 1.1 * around).all()


def test_a_serpentine_of_walls_is_threaded_in_3d():
    # walls of overlapping balls across the box, alternately open at either end (in joint 1)
    walls = []
    for x, (y0, y1) in zip((25, 50, 75), ((0, 72), (28, 100), (0, 72))):
        for y in np.arange(y0, y1 + 1, 6.0):
            walls += [((x, y, z), 0, 6) for z in np.arange(0, 101, 6.0)]
    body = ShellBody(3, walls)
    starts, goals = np.array([[10.0, 50.0, 50.0]]), np.array([[90.0, 50.0, 50.0]])
    traj, status = G.plan_postures(body, starts, goals, NF1Config(resolution=24))
    assert status.tolist() == [G.OK]
    _check(body, traj, starts, goals, status)
    assert _path_length(traj)[0] > 80 + 3 * 2 * 20  # over or under each of the three walls


def test_an_enclosed_goal_is_unreachable_and_bad_ends_fail():
    body = ShellBody(2, [((70, 70), 8, 14), ((25, 25), 0, 8)])
    starts = np.array([[10.0, 80.0], [10.0, 80.0], [25.0, 25.0], [10.0, 80.0], [70.0, 72.0]])
    goals = np.array([[70.0, 72.0], [25.0, 25.0], [10.0, 10.0], [np.nan, np.nan], [72.0, 70.0]])
    traj, status = G.plan_postures(body, starts, goals, NF1Config())
    assert status.tolist() == [G.UNREACHABLE, G.NO_GOAL_CELL, G.NO_START_CELL, G.NO_GOAL_POSTURE, G.OK]
    _check(body, traj, starts, goals, status)
    assert traj.lengths[:4].tolist() == [1, 1, 1, 1]


def test_step_budget_and_eta():
    body = ShellBody(2, [((50, 50), 0, 20)])
    starts, goals = np.array([[50.0, 10.0]]), np.array([[50.0, 90.0]])
    traj, status = G.plan_postures(body, starts, goals, NF1Config(max_steps=10))
    assert status.tolist() == [G.BUDGET] and traj.lengths.tolist() == [11]
    traj, status = G.plan_postures(body, starts, goals, NF1Config(eta=0.37))
    assert status.tolist() == [G.OK]
    _check(body, traj, starts, goals, status, eta=0.37)


def test_plans_are_deterministic_and_independent_of_batching(monkeypatch):
    body = ShellBody(3, [((50, 50, 50), 0, 22), ((20, 70, 30), 0, 12), ((75, 25, 65), 0, 12)])
    rng = np.random.default_rng(0)
    q = rng.uniform(0, 100, (400, 3))
    q = q[body.classify(q) == 0][:60]
    starts, goals = q[:30], q[30:60]
    a, sa = G.plan_postures(body, starts, goals, NF1Config(resolution=20))
    told = []
    b, sb = G.plan_postures(body, starts, goals, NF1Config(resolution=20, chunk=7), told.append)
    assert told == [7, 7, 7, 7, 2]
    monkeypatch.setattr(G, "PATH_ROOM", 0)  # every cell path asked for again, with room
    c, sc = G.plan_postures(body, starts, goals, NF1Config(resolution=20))
    assert (sa == G.OK).all()
    _check(body, a, starts, goals, sa)
    for other, s in ((b, sb), (c, sc)):
        np.testing.assert_array_equal(sa, s)
        np.testing.assert_array_equal(a.lengths, other.lengths)
        np.testing.assert_array_equal(np.nan_to_num(a.postures), np.nan_to_num(other.postures))
        np.testing.assert_array_equal(np.nan_to_num(a.targets), np.nan_to_num(other.targets))


def test_nf1_dispatches_other_bodies_to_the_generic_planner(monkeypatch, body):
    shells = ShellBody(2, [((50, 50), 0, 20)])
    problems = {"start": np.array([[50.0, 10.0]]), "goal": np.array([[50.0, 90.0]])}
    via_nf1 = NF1Planner(NF1Config()).plan(shells, GoalTask(), problems)
    direct, _ = G.plan_postures(shells, problems["start"], problems["goal"], NF1Config())
    np.testing.assert_array_equal(via_nf1.postures, direct.postures)
    np.testing.assert_array_equal(via_nf1.targets, direct.targets)
    assert via_nf1.budget == NF1Config().max_steps

    import callosum.plugins.two_arm_planar.planners.nf1 as nf1_module

    def refuse(*args, **kwargs):
        raise AssertionError("the two-arm body must keep its kernels")

    monkeypatch.setattr(nf1_module, "NF1GridPlanner", refuse)
    two_arm = {"start": np.array([[90, 180, 90, 180.0]]), "goal": np.array([[120, 150, 120, 150.0]])}
    assert NF1Planner(NF1Config()).plan(body, GoalTask(), two_arm).lengths[0] > 1


def test_the_generic_planner_reproduces_the_two_arm_kernels_exactly(body):
    """The same algorithm: through the public interface alone, the two-arm body's plans are
    nf1's own, to the last bit."""
    from callosum.plugins.tasks.sampling import HardSamplerConfig, sample_safe_postures

    rng = np.random.default_rng(7)
    sampler = HardSamplerConfig(mean=(100.0, 80.0, 100.0, 80.0))
    starts, goals = sample_safe_postures(body, 60, rng, sampler), sample_safe_postures(body, 60, rng, sampler)
    kernels = NF1Planner(NF1Config()).plan(body, GoalTask(), {"start": starts, "goal": goals})
    generic, status = G.plan_postures(body, starts, goals, NF1Config())
    assert (status == G.OK).all()
    np.testing.assert_array_equal(kernels.lengths, generic.lengths)
    width = int(kernels.lengths.max())
    np.testing.assert_array_equal(kernels.postures[:, :width], generic.postures[:, :width])
    np.testing.assert_array_equal(kernels.targets[:, :width], generic.targets[:, :width])


def test_straight_line_refuses_touch_targets_on_other_bodies():
    shells = ShellBody(2)
    problems = {"start": np.array([[10.0, 10.0]]), "goal": np.array([[np.nan, np.nan]]), "target_pos": np.array([1.0])}
    with pytest.raises(ValueError, match="ShellBody"):
        StraightLinePlanner(StraightLineConfig()).plan(shells, GoalTask(), problems)


# ------------------------------------------------------------- the planar-chain bodies

CHAIN_BODIES = ("one-arm-planar", "three-link-planar")


def _chain_body(name):
    """The body from the plugin registry; while the registry cannot load (another
    plugin's import failing), from the planar-chain plugin's own hook; else skipped."""
    try:
        from callosum.framework.plugins import registry

        return registry().get("body", name).build()
    except Exception as registry_failure:
        try:
            from callosum.plugins.planar_chain import callosum_bodies
        except ImportError:
            pytest.skip(f"body {name!r} not available: {registry_failure}")
        found = [c for c in callosum_bodies() if c.name == name]
        if not found:
            pytest.skip(f"body {name!r} not available: {registry_failure}")
        return found[0].build()


def _report(name, label, traj, status, starts, goals, seconds):
    ok = status == G.OK
    print(
        f"\n{name}, {label}: {ok.mean():.0%} of {len(ok)} reached, mean path {_path_length(traj)[ok].mean():.1f}° "
        f"(straight {np.linalg.norm(goals - starts, axis=1)[ok].mean():.1f}°), "
        f"{1000 * seconds / len(starts):.1f} ms per plan; statuses {np.bincount(status, minlength=7).tolist()}"
    )


@pytest.mark.parametrize("name", CHAIN_BODIES)
def test_planar_chain_bodies_are_planned(name, capsys):
    """50 uniform safe start/goal pairs, and the pairs of 1000 whose straight line is in
    contact: reached, certified collision-free, η-steps (rates and times are printed)."""
    body = _chain_body(name)
    rng = np.random.default_rng(11)
    lo, hi = body.joint_limits
    q = rng.uniform(lo, hi, (8000, body.n_joints))
    q = q[body.classify(q) == 0][:2000]
    assert len(q) == 2000
    starts, goals = q[:1000], q[1000:]
    cfg = NF1Config()
    G.plan_postures(body, starts[:2], goals[:2], cfg)  # map and compilation out of the timing
    line = StraightLinePlanner(StraightLineConfig()).plan(body, GoalTask(), {"start": starts, "goal": goals})
    blocked = np.flatnonzero(body.polyline_check(line.postures, line.lengths)[1] >= 0)
    for label, rows in (("uniform safe pairs", np.arange(50)), ("straight line in contact", blocked)):
        if not len(rows):
            continue
        began = time.perf_counter()
        traj, status = G.plan_postures(body, starts[rows], goals[rows], cfg)
        seconds = time.perf_counter() - began
        _check(body, traj, starts[rows], goals[rows], status)
        with capsys.disabled():
            _report(name, label, traj, status, starts[rows], goals[rows], seconds)
        assert (status == G.OK).mean() >= 0.9

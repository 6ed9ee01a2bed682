"""Probe ``closed-loop-fixed-points`` (issue 32, item 4; beyond the dissertation).

The network and the body as one dynamical system (:mod:`callosum.plugins.probes.closed_loop`):
the joint state is (network state, posture) and one step is the rollout's, the input
re-encoded from the posture each step, so the input follows the movement instead of
being held (the ``fixed-points`` probe holds it). A problem fixes the goal and targets,
so each problem is its own map. Its fixed points are the arm at rest with the state
stationary; their stability is read from the eigenvalues of the joint Jacobian
(stable: all |λ| < 1; saddle; unstable: all > 1), found by
:mod:`callosum.plugins.probes.fixed_point_search` (Adam on ½‖f(z) − z‖², float64 Newton
polish to ‖f(z) − z‖∞ < ``residual``, merged by error bounds).

Which problems: the first ``problems`` evaluation problems are driven (the run's
rollout, its flat step cap) and scored; the fixed points are searched on the first
``stopped`` of those that end *stopped* (|out| below the stop threshold away from the
goal: the stopped-short failures) and on the first ``others`` of the rest, for
comparison. Starts per problem (``inits``): its own end state, states on its orbit
(the map iterated ``max_steps`` steps from the settled state at the start, no stop
rule), those with noise, and uniform ones (the state over the range the orbits visit,
the posture within the joint limits). Adam descends on the map without the kinematic
step's η bound (the same fixed points and Jacobians there; the bound makes a plateau),
the polish and the classes are on the true map.

Relation to behaviour, declared before any number was seen: a trajectory **ends at**
a stable fixed point when its end state (the network state after its last step and
the posture it rests at) lies within ``near_posture`` degrees on every joint and within
``near_state`` on every state unit of one; ``end_distance`` is the larger of the two
distances each divided by its bound (≤ 1: ends at it), to the nearest stable point by
that measure.

Rows, per searched problem (condition = its outcome, step = problem index):
``n_stable``, ``n_saddle``, ``n_unstable``, ``max_radius``, ``max_residual``,
``end_distance``, ``end_posture_distance`` (degrees, max joint), ``end_state_distance``
(max unit), ``ends_at_stable`` (0/1), ``end_goal_error`` (degrees from the goal posture,
where the task has one); per point (condition ``outcome:problem``, step = point index):
``residual``, ``radius``, ``class`` (index into ``fixed_point_search.CLASSES``), ``error_bound``,
``goal_error`` (degrees, max joint: a stable point away from the goal is a spurious
attractor). Population: ``stopped_share`` (of the problems driven), ``n_stopped``
(searched), ``stopped_at_stable`` (the fraction of the searched stopped-short
trajectories that end at a stable fixed point; absent when none stopped). The points
go to ``closed_loop_fixed_points.npz``: ``z`` (joint state), ``state``, ``posture``
(degrees), ``class``, ``radius``, ``residual``, ``q``, ``eigenvalues``, ``problem``; and
the end states: ``end_problem``, ``end_outcome``, ``end_state``, ``end_posture``.

What it decides: the fixed points of each closed loop to the polish's precision, and
whether stopped-short trajectories end at one; it cannot prove that none was missed
(the search is from finitely many starts).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import Field

from callosum.api import (
    Component,
    ProbeConfig,
    ProbeContext,
    ProbeResult,
    Rows,
    RunShape,
    as_problems,
    hookimpl,
    problem_arrays,
)
from callosum.framework.drive.rollout import drive_from
from callosum.framework.drive.scoring import score
from callosum.plugins.probes import fixed_point_search as search
from callosum.plugins.probes.closed_loop import ClosedLoop


class ClosedLoopConfig(ProbeConfig):
    problems: int = Field(100, ge=1, description="evaluation problems driven and scored")
    stopped: int = Field(12, ge=0, description="stopped-short problems searched (the first ones)")
    others: int = Field(4, ge=0, description="problems of other outcomes searched (the first ones)")
    inits: int = Field(128, ge=4, description="starts per problem")
    iterations: int = Field(800, ge=1, description="Adam steps of the search")
    lr: float = Field(0.02, gt=0)
    tolerance: float = Field(1e-5, gt=0, description="search: q = ½‖f(z) − z‖² below this is polished")
    newton: int = Field(60, ge=1, description="polish: most float64 Newton steps")
    residual: float = Field(1e-12, gt=0, description="polish: keep points with ‖f(z) − z‖∞ below this")
    merge: float = Field(10.0, gt=0, description="merge points within this many times their error bounds")
    near_posture: float = Field(2.0, gt=0, description="ends at a point: every joint within this (degrees)")
    near_state: float = Field(0.05, gt=0, description="ends at a point: every state unit within this")


def nearest(
    state: np.ndarray, posture: np.ndarray, points_state: np.ndarray, points_posture: np.ndarray, cfg: ClosedLoopConfig
) -> tuple[float, float, float, int]:
    """(distance, posture distance, state distance, index) of the nearest point by
    max(max-joint distance / near_posture, max-unit distance / near_state); index −1 and
    infinite distances when there is none."""
    if not len(points_state):
        return np.inf, np.inf, np.inf, -1
    dq = np.abs(points_posture - posture[None]).max(1)
    ds = np.abs(points_state - state[None]).max(1)
    d = np.maximum(dq / cfg.near_posture, ds / cfg.near_state)
    i = int(d.argmin())
    return float(d[i]), float(dq[i]), float(ds[i]), i


def chosen(outcome: np.ndarray, cfg: ClosedLoopConfig) -> np.ndarray:
    """The problems searched: the first ``stopped`` stopped ones and the first ``others``
    of the rest, in problem order."""
    stopped = np.flatnonzero(outcome == "stopped")[: cfg.stopped]
    rest = np.flatnonzero(outcome != "stopped")[: cfg.others]
    return np.sort(np.concatenate([stopped, rest]))


def starts(
    loop: ClosedLoop, rows: np.ndarray, ends: np.ndarray, orbits: np.ndarray, k: int, rng: np.random.Generator
) -> np.ndarray:
    """Starts (len(rows), k, size): each problem's end state, then states of its orbit
    (half), those with noise (sd 0.05, a quarter) and uniform ones."""
    t, p, size = orbits.shape
    own = orbits[rng.integers(0, t, (p, k)), np.arange(p)[:, None]]  # (p, k, size)
    noisy = own + rng.normal(0.0, 0.05, own.shape)
    lo, hi = orbits[..., : loop.n_state].min((0, 1)), orbits[..., : loop.n_state].max((0, 1))
    uniform = np.concatenate(
        [rng.uniform(lo, hi, (p, k, loop.n_state)), rng.uniform(-1, 1, (p, k, size - loop.n_state))], -1
    )
    half, quarter = k // 2, k // 4
    out = np.concatenate(
        [ends[:, None], own[:, 1:half], noisy[:, half : half + quarter], uniform[:, half + quarter :]], 1
    )
    assert out.shape == (p, k, size)
    return out


class ClosedLoopFixedPoints:
    def __init__(self, config: ClosedLoopConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        if not shape.recurrent:
            return "closed-loop fixed points need a recurrent network: its state is half the joint state"
        state = shape.network.initial_state(1) if hasattr(shape.network, "initial_state") else None
        if not torch.is_tensor(state) or state.ndim != 2:
            return "closed-loop fixed points need a network whose state is one tensor (batch, units)"
        if hasattr(shape.body, "step_state"):
            return "closed-loop fixed points need a body whose state is its posture (this one carries more)"
        return None

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg, rows = self.config, ctx.rows()
        problems = ctx.problems(cfg.problems)
        traj, _, final = drive_from(ctx.model, ctx.body, ctx.task, problems, ctx.rollout, settle=ctx.settle)
        outcome = np.asarray(score(ctx.body, ctx.task, problems, traj).outcome, dtype=str)
        rows.population("stopped_share", np.mean(outcome == "stopped"))
        pick = chosen(outcome, cfg)
        sub = as_problems({k: np.asarray(v)[pick] for k, v in problem_arrays(problems).items()})
        loop = ClosedLoop.of(ctx.model, ctx.body, ctx.task, sub, ctx.rollout.eta)
        local = np.arange(len(pick))
        ends = loop.joint(final.double().numpy()[pick], traj.final()[pick])
        found: list[dict[str, np.ndarray]] = []
        if len(pick):
            z0 = loop.joint(loop.settled(local, ctx.settle), np.asarray(sub["start"], dtype=float))
            orbits = loop.orbit(local, z0, ctx.rollout.max_steps)
            z = starts(loop, local, ends, orbits, cfg.inits, ctx.rng)
            index = np.repeat(local, cfg.inits)
            fmap = search.torch_map(loop.step, index, loop.unbounded)
            found = search.find(fmap, z.reshape(-1, loop.size), index, cfg)
        goals = np.asarray(ctx.task.goal_postures(ctx.body, sub), dtype=float)
        at = []
        for i, points in enumerate(found):
            at.append(self._rows(rows, loop, int(pick[i]), outcome[pick[i]], points, ends[i], goals[i]))
        stopped = np.array([a for a, o in zip(at, outcome[pick]) if o == "stopped"], dtype=float)
        rows.population("n_stopped", len(stopped))
        if len(stopped):
            rows.population("stopped_at_stable", stopped.mean())
        return ProbeResult(rows, [self._save(ctx, loop, pick, outcome, ends, found)])

    def _rows(
        self,
        rows: Rows,
        loop: ClosedLoop,
        problem: int,
        outcome: str,
        points: dict[str, np.ndarray],
        end: np.ndarray,
        goal: np.ndarray,
    ) -> bool:
        """The rows of one searched problem; whether its trajectory ends at a stable point."""
        cfg, cls = self.config, points["class"]
        search.point_rows(rows, points, outcome, problem)
        posture = loop.posture(points["x"])
        end_posture = loop.posture(end)
        if np.isfinite(goal).all():
            rows.population("end_goal_error", np.abs(end_posture - goal).max(), outcome, problem)
        if len(cls) and np.isfinite(goal).all():
            label = f"{outcome}:{problem}"
            rows.population("goal_error", np.abs(posture - goal[None]).max(1), label, np.arange(len(cls)))
        stable = cls == 0
        d, dq, ds, _ = nearest(
            end[: loop.n_state], end_posture, points["x"][stable, : loop.n_state], posture[stable], cfg
        )
        if np.isfinite(d):
            rows.population("end_distance", d, outcome, problem)
            rows.population("end_posture_distance", dq, outcome, problem)
            rows.population("end_state_distance", ds, outcome, problem)
        rows.population("ends_at_stable", float(d <= 1.0), outcome, problem)
        return bool(d <= 1.0)

    def _save(
        self,
        ctx: ProbeContext,
        loop: ClosedLoop,
        pick: np.ndarray,
        outcome: np.ndarray,
        ends: np.ndarray,
        found: list[dict[str, np.ndarray]],
    ) -> tuple[str, Path]:
        """Every fixed point found and every searched end state (``closed_loop_fixed_points.npz``)."""
        size, n = loop.size, loop.n_state
        cat = lambda key, empty: np.concatenate([p[key] for p in found]) if found else empty  # noqa: E731
        z = cat("x", np.zeros((0, size)))
        arrays: dict[str, Any] = {
            "z": z,
            "state": z[:, :n],
            "posture": loop.posture(z),
            "class": cat("class", np.zeros(0, dtype=int)),
            "radius": cat("radius", np.zeros(0)),
            "residual": cat("residual", np.zeros(0)),
            "q": cat("q", np.zeros(0)),
            "eigenvalues": cat("eigenvalues", np.zeros((0, size), dtype=complex)),
            "problem": np.concatenate([np.full(len(p["class"]), pick[i]) for i, p in enumerate(found)])
            if found
            else np.zeros(0, dtype=int),
            "end_problem": pick,
            "end_outcome": outcome[pick],
            "end_state": ends[:, :n],
            "end_posture": loop.posture(ends),
        }
        return "closed_loop_fixed_points", search.save_points(ctx.path("closed_loop_fixed_points.npz"), arrays)


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "closed-loop-fixed-points",
            ClosedLoopFixedPoints,
            ClosedLoopConfig,
            "Fixed points of network and body as one system (state and posture), classed by the joint "
            "Jacobian, and whether stopped-short trajectories end at a stable one.",
        )
    ]

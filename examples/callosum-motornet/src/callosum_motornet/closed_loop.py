"""Probe ``motornet-closed-loop-fixed-points``: the network and the muscle arms as one
dynamical system, with the body's full state.

The joint state is z = (h, b): the network's state h (one tensor, (n, units)) and, arm
by arm, MotorNet's own state: the joint angles and velocities (4: rad, rad/s) and the
muscle state (7 × 6: activation, length, velocity, passive and active force–length
factors, active force, force), the muscle's entries in its own scales (lengths over
``l0_ce``, velocities over ``vmax``, forces over the maximal isometric force) so that
no coordinate dwarfs the rest; a diagonal change of coordinates leaves every
eigenvalue of the Jacobian as it is. MotorNet's geometry, Cartesian and fingertip
entries are functions of the joint state and are recomputed from it. One step of the
map is the movement's: MotorNet's observation of the state (target, hand,
proprioception), the network's step, MotorNet's integration, all in float64 on copies of
the network and the effector, so every derivative is torch's own. The two force–length
factors and the active force are written by a step but not read by the next one: their
Jacobian columns are zero (eigenvalue 0), which never changes a class.

Which maps: the centre-out reaches of the tuning probe (:mod:`callosum_motornet.tuning`):
``directions`` targets ``distance`` from the centre posture under each of the body's
cues; a problem fixes the targets, so each is its own map. The **movement** is the map
iterated ``steps`` times from rest at the centre posture and the network's initial
state (the trainer's movement, in float64). Starts per problem (``inits``): the
movement's end, where it goes when the map runs on (``horizon`` times as long: a stable
point that attracts slowly is where q is too flat for Adam to get to), states of its
second half, those with noise (sd 0.01) and uniform ones over the range the movements
visit; the search is
:mod:`callosum.plugins.probes.fixed_point_search` (Adam on ½‖f(z) − z‖², float64 Newton
polish to ‖f(z) − z‖∞ < ``residual``, merged by error bounds, classed by the eigenvalues
of the joint Jacobian).

The muscle makes the map piecewise smooth: MotorNet's Hill force–velocity curve has
a kink at zero muscle velocity (its shortening and lengthening branches meet there with
different slopes), and an arm at rest sits on it, so the Jacobian at a rest point is
one-sided (torch takes the branch each muscle's float velocity, ±1e-15, falls on) and
its class says what that side does. Each point is therefore also kicked: ``kicks``
random displacements of size ``kick`` (normalised coordinates), iterated ``horizon`` ×
the movement's length; ``returns`` is the fraction that come back within ``kick``/10,
the nonlinear test of attraction that holds on every side of the kink.

Relation to behaviour, declared before any number was seen: a movement **ends at** a
stable fixed point when its end posture is within ``near_posture`` degrees on every
joint and its network state within ``near_state`` on every unit of one (the kinematic
probe's measure, :func:`~callosum.plugins.probes.closed_loop_fixed_points.nearest`); it
**settles at** one when the movement run on (``horizon`` times its length) does.

Rows per problem (condition = cue, step = direction index): ``n_stable``, ``n_saddle``,
``n_unstable``, ``max_radius``, ``max_residual``; ``end_distance`` (to the nearest
stable point, ≤ 1: ends at it), ``ends_at_stable`` and ``settles_at_stable`` (0/1),
``end_speed`` (the fastest
joint at the movement's end, deg/s), ``end_hand_error`` (m: the cued hands' largest
distance from their targets at the end), ``point_hand_error`` (m: the same at the
stable point nearest the end); per point (condition ``cue:direction``, step = point
index) ``residual``, ``radius``, ``class``, ``error_bound``, ``returns``. Per cue
(step −1): ``share_ends_at_stable`` and ``share_settles_at_stable`` (the fractions of
its problems) and ``stable_per_problem``. The points go to
``closed_loop_fixed_points.npz`` (``z``, ``posture`` in degrees, ``class``, ``radius``,
``residual``, ``eigenvalues``, ``problem``, and ``end_z``, ``cue``, ``direction``).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch
from pydantic import Field

from callosum.api import Network, ProbeConfig, ProbeContext, ProbeResult, RunShape
from callosum.plugins.probes import fixed_point_search as search
from callosum.plugins.probes.closed_loop_fixed_points import nearest
from callosum_motornet.arms import MuscleArms, State, make_effector
from callosum_motornet.reach import CentreOut
from callosum_motornet.tuning import cues, movement_targets

PER_ARM = 4 + 7 * 6  # joint angles and velocities, the muscle state


class MuscleLoopConfig(ProbeConfig):
    directions: int = Field(8, ge=1, description="reach directions, evenly spaced from 0°")
    distance: float | None = Field(None, gt=0, description="target distance, m (None: the task's)")
    steps: int | None = Field(None, ge=1, description="network steps of a movement (None: the rollout's max_steps)")
    inits: int = Field(32, ge=4, description="starts per problem")
    horizon: int = Field(10, ge=1, description="the map run on this many times a movement's length, for starts")
    iterations: int = Field(800, ge=1, description="Adam steps of the search")
    lr: float = Field(0.01, gt=0)
    tolerance: float = Field(1e-5, gt=0, description="search: q = ½‖f(z) − z‖² below this is polished")
    newton: int = Field(60, ge=1, description="polish: most float64 Newton steps")
    residual: float = Field(1e-11, gt=0, description="polish: keep points with ‖f(z) − z‖∞ below this")
    merge: float = Field(10.0, gt=0, description="merge points within this many times their error bounds")
    kicks: int = Field(8, ge=1, description="random displacements of each point, to test its attraction")
    kick: float = Field(1e-4, gt=0, description="their size (normalised coordinates)")
    near_posture: float = Field(2.0, gt=0, description="ends at a point: every joint within this (degrees)")
    near_state: float = Field(0.05, gt=0, description="ends at a point: every network unit within this")


class MuscleLoop:
    """The closed-loop map f(rows, z) of a network on MuscleArms, one map per target set."""

    def __init__(self, model: Network, body: MuscleArms, task: CentreOut, targets: np.ndarray) -> None:
        self.model = copy.deepcopy(model).double().eval()
        self.body = copy.copy(body)
        self.body.effector = make_effector(body.config.timestep, body.config.damping).double()  # the body's, fresh
        self.task, self.k = task, body.k
        self.targets = torch.as_tensor(targets, dtype=torch.float64)  # (problems, k, 2)
        muscle = self.body.effector.muscle
        scale = torch.ones(7, 6, dtype=torch.float64)
        scale[1], scale[2], scale[6] = muscle.l0_ce.reshape(6), muscle.vmax.reshape(6), muscle.max_iso_force.reshape(6)
        self.scale = scale
        self.n_state = int(self.model.initial_state(1).shape[1])
        self.size = self.n_state + self.k * PER_ARM

    def vector(self, h: torch.Tensor, state: State) -> torch.Tensor:
        """Joint states (n, size) from network states h (n, units) and MotorNet states."""
        n = len(h)
        per = torch.cat([state["joint"], (state["muscle"] / self.scale).reshape(self.k * n, -1)], -1)
        return torch.cat([h, per.reshape(self.k, n, PER_ARM).transpose(0, 1).reshape(n, -1)], -1)

    def split(self, z: torch.Tensor) -> tuple[torch.Tensor, State]:
        """The network state and MotorNet's whole state (arm-major rows) of joint states z."""
        n, eff = len(z), self.body.effector
        per = z[:, self.n_state :].reshape(n, self.k, PER_ARM).transpose(0, 1).reshape(self.k * n, PER_ARM)
        joint = per[:, :4]
        cartesian = eff.joint2cartesian(joint_state=joint)
        state = {
            "joint": joint,
            "muscle": per[:, 4:].reshape(-1, 7, 6) * self.scale,
            "geometry": eff.get_geometry(joint),
            "cartesian": cartesian,
            "fingertip": cartesian.chunk(2, dim=-1)[0],
        }
        return z[:, : self.n_state], state

    def start(self, start: np.ndarray) -> np.ndarray:
        """Joint states at rest at postures ``start`` with the network's initial state."""
        state = self.body.initial_state(start)
        state = {k: v.double() for k, v in state.items()}
        return self.vector(self.model.initial_state(len(start)).double(), state).detach().numpy()

    def step(self, rows: np.ndarray, z: torch.Tensor) -> torch.Tensor:
        h, state = self.split(z)
        out, h_next, _ = self.model.step(self.task.observe(self.body, state, self.targets[rows]), h)
        return self.vector(h_next, self.body.step_tensor(state, out))

    def posture(self, z: np.ndarray) -> np.ndarray:
        """Every arm's (shoulder, elbow), degrees, of joint states z (n, size)."""
        per = np.asarray(z)[:, self.n_state :].reshape(len(z), self.k, PER_ARM)
        return np.rad2deg(per[:, :, :2]).reshape(len(z), 2 * self.k)

    def speed(self, z: np.ndarray) -> np.ndarray:
        """The fastest joint's speed, deg/s, of joint states z (n, size)."""
        per = np.asarray(z)[:, self.n_state :].reshape(len(z), self.k, PER_ARM)
        return np.rad2deg(np.abs(per[:, :, 2:4])).reshape(len(z), 2 * self.k).max(1)

    def hand_error(self, rows: np.ndarray, z: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The cued hands' largest distance from their targets (m), joint states z of maps rows."""
        with torch.no_grad():
            hands = self.body.hand_tensor(self.split(torch.as_tensor(z))[1])
        error = torch.linalg.vector_norm(hands - self.targets[rows], dim=-1).numpy()
        return np.where(mask, error, 0.0).max(1)

    @torch.no_grad()
    def returns(
        self, rows: np.ndarray, x: np.ndarray, kicks: int, size: float, steps: int, rng: np.random.Generator
    ) -> np.ndarray:
        """The fraction of ``kicks`` displacements of size ``size`` of each point x (n, size)
        of maps ``rows`` that the map brings back within size/10 in ``steps`` steps."""
        if not len(x):
            return np.zeros(0)
        kick = rng.normal(size=(len(x), kicks, x.shape[1]))
        kick *= size / np.linalg.norm(kick, axis=-1, keepdims=True)
        z = torch.as_tensor((x[:, None] + kick).reshape(-1, x.shape[1]))
        index = np.repeat(rows, kicks)
        for _ in range(steps):
            z = self.step(index, z)
        back = np.linalg.norm(z.numpy().reshape(len(x), kicks, -1) - x[:, None], axis=-1) <= size / 10
        return back.mean(1)

    @torch.no_grad()
    def orbit(self, z0: np.ndarray, steps: int) -> np.ndarray:
        """Joint states (steps + 1, problems, size) of the movements from z0."""
        rows, z, out = np.arange(len(z0)), torch.as_tensor(z0), [np.asarray(z0)]
        for _ in range(steps):
            z = self.step(rows, z)
            out.append(z.numpy())
        return np.stack(out)


def starts(orbits: np.ndarray, later: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Starts (problems, k, size): the end, where the map runs on to (``later``),
    second-half states (half), those with noise (a quarter) and uniform ones over the
    range the movements visit."""
    t, p, size = orbits.shape
    late = orbits[rng.integers(t // 2, t, (p, k)), np.arange(p)[:, None]]
    lo, hi = orbits.min((0, 1)), orbits.max((0, 1))
    half, quarter = k // 2, k // 4
    noisy = late[:, half : half + quarter] + rng.normal(0.0, 0.01, (p, quarter, size))
    uniform = rng.uniform(lo, hi, (p, k - half - quarter, size))
    return np.concatenate([orbits[-1][:, None], later[:, None], late[:, 2:half], noisy, uniform], 1)


class MuscleClosedLoop:
    def __init__(self, config: MuscleLoopConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        if not isinstance(shape.task, CentreOut) or not isinstance(shape.body, MuscleArms):
            return "it reaches centre-out with a MotorNet body: the task must be motornet-centre-out"
        state = shape.network.initial_state(1) if shape.recurrent else None
        if not torch.is_tensor(state) or state.ndim != 2:
            return "closed-loop fixed points need a recurrent network whose state is one tensor (batch, units)"
        return None

    def run(self, ctx: ProbeContext) -> ProbeResult:
        c, body, task, rows = self.config, ctx.body, ctx.task, ctx.rows()
        assert isinstance(body, MuscleArms) and isinstance(task, CentreOut)  # unfit says so
        masks = cues(body)
        names = np.repeat(list(masks), c.directions)
        direction = np.tile(np.arange(c.directions), len(masks))
        mask = np.repeat(np.stack(list(masks.values())), c.directions, axis=0)  # (problems, k)
        start, targets = movement_targets(body, task, mask, c.directions, c.distance)
        loop = MuscleLoop(ctx.model, body, task, targets)
        steps = c.steps or ctx.rollout.max_steps
        orbits = loop.orbit(loop.start(start), steps)
        later = loop.orbit(orbits[-1], (c.horizon - 1) * steps)[-1] if c.horizon > 1 else orbits[-1]
        ends, problems = orbits[-1], np.arange(len(start))
        index = np.repeat(problems, c.inits)
        z = starts(orbits, later, c.inits, ctx.rng).reshape(-1, loop.size)
        found = search.find(search.torch_map(loop.step, index), z, index, c)
        end_error = loop.hand_error(problems, ends, mask)
        owner = np.concatenate([np.full(len(points["x"]), p) for p, points in enumerate(found)])
        every = np.concatenate([points["x"] for points in found])
        back = np.split(
            loop.returns(owner, every, c.kicks, c.kick, c.horizon * steps, ctx.rng),
            np.cumsum([len(points["x"]) for points in found])[:-1],
        )
        at, settles = np.zeros(len(problems)), np.zeros(len(problems))
        for p, points in enumerate(found):
            cue, d = str(names[p]), int(direction[p])
            search.point_rows(rows, points, cue, d)
            points["returns"] = back[p]
            rows.population("returns", points["returns"], f"{cue}:{d}", np.arange(len(points["x"])))
            stable = points["x"][points["class"] == 0]
            dist, i = self._nearest(loop, ends[p], stable)
            at[p], settles[p] = dist <= 1.0, self._nearest(loop, later[p], stable)[0] <= 1.0
            if np.isfinite(dist):
                rows.population("end_distance", dist, cue, d)
                error = loop.hand_error(np.array([p]), stable[i : i + 1], mask[p : p + 1])[0]
                rows.population("point_hand_error", error, cue, d)
            rows.population("ends_at_stable", at[p], cue, d)
            rows.population("settles_at_stable", settles[p], cue, d)
            rows.population("end_speed", loop.speed(ends[p : p + 1])[0], cue, d)
            rows.population("end_hand_error", end_error[p], cue, d)
        for cue in masks:
            mine = np.flatnonzero(names == cue)
            rows.population("share_ends_at_stable", at[mine].mean(), cue, -1)
            rows.population("share_settles_at_stable", settles[mine].mean(), cue, -1)
            rows.population("stable_per_problem", np.mean([(found[p]["class"] == 0).sum() for p in mine]), cue, -1)
        return ProbeResult(rows, [self._save(ctx, loop, found, ends, names, direction)])

    def _nearest(self, loop: MuscleLoop, z: np.ndarray, stable: np.ndarray) -> tuple[float, int]:
        """(distance, index) of the stable point nearest joint state z, by the declared measure."""
        n = loop.n_state
        dist, _, _, i = nearest(z[:n], loop.posture(z[None])[0], stable[:, :n], loop.posture(stable), self.config)
        return dist, i

    def _save(
        self, ctx: ProbeContext, loop: MuscleLoop, found: list[dict[str, np.ndarray]], ends: np.ndarray,
        names: np.ndarray, direction: np.ndarray,
    ) -> tuple[str, Any]:  # fmt: skip
        z = np.concatenate([p["x"] for p in found]) if found else np.zeros((0, loop.size))
        arrays = {
            "z": z,
            "posture": loop.posture(z),
            "class": np.concatenate([p["class"] for p in found]),
            "radius": np.concatenate([p["radius"] for p in found]),
            "residual": np.concatenate([p["residual"] for p in found]),
            "eigenvalues": np.concatenate([p["eigenvalues"] for p in found]),
            "returns": np.concatenate([p["returns"] for p in found]),
            "problem": np.concatenate([np.full(len(p["class"]), i) for i, p in enumerate(found)]),
            "end_z": ends,
            "cue": names.astype(str),
            "direction": direction,
        }
        return "closed_loop_fixed_points", search.save_points(ctx.path("closed_loop_fixed_points.npz"), arrays)

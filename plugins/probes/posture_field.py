"""Probe ``posture-field`` (Kettner; Figs. 12, 34): activity as a function of one hand's
workspace position.

A hand is an effector's tip; ``hands`` names the effectors whose fields are read (None,
the default: every effector of the body, in its order; rows are labelled by the name).
Each hand in turn is placed on a ``grid`` × ``grid`` grid over its workspace (the 2nd–98th
percentile box of where that hand is in random-but-hard safe postures), every other
effector held still; grid points out of reach or outside the joint limits (not
*reachable*) and postures that are not safe are left out. The network sees each posture
with no target, and each unit's field is fitted by the planar gain field a + b·x + c·y
(``a``, ``b``, ``c``, ``r2``); ``range`` is the field's max − min and ``saturated`` the
share of the field below 0.1 or above 0.9 of the unit's range (a sharply bounded field is
mostly saturated with a narrow edge).

**Held arm.** Only where the body has another effector (the held joints are every joint
outside the moving effector's). ``other`` = None (the default) chooses their posture
automatically: among declared candidates — the mean of the random-but-hard safe
postures, then a ``levels`` × … × ``levels`` grid of the held joints over each held
effector's limits (the two-arm body: the held arm's shoulder and elbow, ``levels``²) —
the one that keeps the most reachable grid points safe, ties going to the one nearest
(in joint degrees) that mean posture, i.e. the most typical posture that leaves the
workspace free. An explicit ``other`` (n_joints angles; only the held joints are used)
overrides it. Per hand: ``reachable`` grid points, ``points`` safe ones fitted,
``safe_share`` = points / reachable, and each held joint's angle (degrees) named by its
place in its effector: ``held_shoulder``, ``held_elbow``, then ``held_joint2`` …, step =
the held effector's index among the held ones (the two-arm body: the other arm's
``held_shoulder`` / ``held_elbow``, step 0). A body of one effector holds nothing: no
``held_*`` rows, and ``other`` is not used.

**Posture of a hand position.** The moving effector's joints are ``body.hand_ik``'s for
each grid point: the two-link arm's closed form, and for a redundant limb (more joints
than a tip position fixes, e.g. ``three-link-planar``) the one posture of the family that
the body's documented redundancy rule picks (three-link-planar: the valid posture of
largest clearance). The field is read there, so on a redundant limb it is the activity
along that rule's postures as a function of hand position — a unit that reads the joint
angles sees the rule's choice too, not the hand position alone; another rule would give
another field.

**Reading.** A feedforward net is read on its first response to the posture. A recurrent
net (``model.recurrent``) is read *at rest*: stepped on the fixed withheld input from its
initial state until every unit moves less than ``rest_tol`` in one step (at most
``rest_steps`` steps), its activity read at the first step that met the criterion.
``rest_share`` is the share of points that met it (the rest read at the cap),
``steps_to_rest`` the mean steps taken by those, ``rest_delta_max`` the largest last
step over all points.

``mean_r2_joints`` is the mean R² of each field fitted as linear in the moving
effector's joint angles instead (a + Σ bⱼ·θⱼ): beside ``mean_r2`` it tells a field that
follows the hand (both high) from one that follows the joints (a redundant limb's rule
can make the posture jump between neighbouring hand positions: there ``mean_r2`` falls
and ``mean_r2_joints`` need not).

What the numbers decide: ``r2`` near 1 says a unit's field is planar (a gain field, as
Kettner found); a low ``r2`` with a high ``saturated`` says it is sharply bounded instead.
Either reading covers the workspace the probe saw: a ``safe_share`` well below 1 means the
field was measured on part of it only, and a ``rest_share`` below 1 means some readings
were not at rest; both qualify any verdict drawn from ``mean_r2`` or ``saturated``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
from pydantic import Field

from callosum.api import (
    Component,
    ProbeConfig,
    ProbeContext,
    ProbeResult,
    Record,
    RunShape,
    effector_names,
    hookimpl,
)
from callosum.framework.probes import unit_panels
from callosum.framework.probes.record import tips_of
from callosum.plugins.probes import stats, trials
from callosum.plugins.tasks.sampling import HardSamplerConfig, sample_safe_postures

if TYPE_CHECKING:
    from callosum.api import Body, Network


HELD_NAMES = {0: "held_shoulder", 1: "held_elbow"}
"""Row names of a held effector's first joints (its place k ≥ 2: ``held_joint{k}``)."""


class PostureFieldConfig(ProbeConfig):
    hands: tuple[str, ...] | None = Field(
        None, min_length=1, description="effectors whose hand moves (their names); None: every effector"
    )
    grid: int = Field(15, ge=3, description="grid points per workspace axis")
    other: tuple[float, ...] | None = Field(
        None,
        description="posture held still (degrees, one per joint; only the joints outside the moving "
        "effector are used); None: chosen automatically to keep the most grid points safe",
    )
    levels: int = Field(9, ge=2, description="automatic held posture: candidate angles per held joint over its limits")
    rest_tol: float = Field(1e-5, gt=0, description="recurrent nets: at rest when no unit moves this much in a step")
    rest_steps: int = Field(2000, ge=2, description="recurrent nets: most steps taken towards rest")
    figures: bool = True


def reachable(body: Body, side: int, points: np.ndarray) -> np.ndarray:
    """Which ``points`` (m, 2) hand ``side`` (an effector index) reaches within the joint limits."""
    tips = np.zeros((len(points), len(body.effectors), 2))
    tips[:, side] = points
    return body.hand_ik(tips)[1][:, side]


def held_effectors(body: Body, side: int) -> list[int]:
    """The effectors (indices) held still while hand ``side`` moves: every other one."""
    return [k for k in range(len(body.effectors)) if k != side]


def held_joints(body: Body, side: int) -> list[int]:
    """The joints held while hand ``side`` moves: those of every other effector, in the
    body's order (none on a body of one effector)."""
    moving = set(body.effectors[side].joints)
    return [j for k in held_effectors(body, side) for j in body.effectors[k].joints if j not in moving]


def held_posture(body: Body, side: int, points: np.ndarray, typical: np.ndarray, levels: int) -> tuple[np.ndarray, int]:
    """The held joints' posture keeping the most of ``points`` (reachable, (m, 2)) safe
    while hand ``side`` visits them: candidates ``typical`` (n_joints,) and a ``levels``
    grid per held joint over its effector's limits (``levels``² for the two-arm body's
    held arm); ties to the one nearest ``typical``. Returns (posture (n_joints,), safe
    count); with nothing held, ``typical`` itself."""
    joints = held_joints(body, side)
    q, _ = trials.one_hand_postures(body, side, points, typical)  # (m, n_joints), the rest at typical
    if not joints:
        return typical.astype(float).copy(), int((body.classify(q) == 0).sum())
    limits = {j: body.effectors[k].limits for k in held_effectors(body, side) for j in body.effectors[k].joints}
    axes = [np.linspace(*limits[j], levels) for j in joints]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(joints))
    candidates = np.concatenate([typical[joints][None], grid])  # (k, held joints)
    trial = np.repeat(q[None], len(candidates), 0)
    trial[..., joints] = candidates[:, None]
    safe = (body.classify(trial) == 0).sum(1)
    distance = np.linalg.norm(candidates - typical[joints], axis=1)
    best = np.lexsort((distance, -safe))[0]  # most safe, then nearest
    out = typical.astype(float).copy()
    out[joints] = candidates[best]
    return out, int(safe[best])


@torch.no_grad()
def at_rest(model: Network, x: np.ndarray, tol: float, cap: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step ``model`` on the fixed inputs ``x`` (n, inputs) from its initial state until no
    unit moves ``tol`` or more in one step (at most ``cap`` steps). Returns the activity
    (n, units) at the first step each row met that, the step count (0: not met; read at
    the cap) and the largest unit change of its last step."""
    n = len(x)
    inputs = torch.from_numpy(np.asarray(x, dtype=np.float32))

    def activity(state: object) -> tuple[object, np.ndarray]:
        _, state, layers = model.step(inputs, state)
        return state, torch.cat(list(layers.values()), dim=-1).double().numpy()

    state, previous = activity(model.initial_state(n))
    read, when, delta = previous.copy(), np.zeros(n, dtype=np.int64), np.full(n, np.inf)
    for k in range(2, cap + 1):
        state, h = activity(state)
        moved = np.abs(h - previous).max(1)
        now = when == 0
        read[now] = h[now]
        delta[now] = moved[now]
        when[now & (moved < tol)] = k
        if (when > 0).all():
            break
        previous = h
    return read, when, delta


class PostureField:
    def __init__(self, config: PostureFieldConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        return None if shape.body is None else self._unfit_body(shape.body)

    def _unfit_body(self, body: Body) -> str | None:
        cfg, names = self.config, effector_names(body)
        missing = [h for h in cfg.hands or () if h not in names]
        if missing:
            return f"no effector {missing[0]!r} to move (effectors: {', '.join(names)})"
        if cfg.other is not None and len(cfg.other) != body.n_joints:
            return f"'other' gives {len(cfg.other)} joint angles; the body has {body.n_joints} joints"
        return None

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg, body = self.config, ctx.body
        reason = self._unfit_body(body)
        if reason:
            raise ValueError(reason)
        names = effector_names(body)
        rows, artifacts = ctx.rows(), []
        hard = sample_safe_postures(body, 2000, ctx.rng, HardSamplerConfig())
        tips, typical = trials.hands(body, hard), hard.mean(0)
        for side in cfg.hands or names:
            h = names.index(side)
            points = trials.grid_points(np.percentile(tips[:, h], [2.0, 98.0], axis=0).T, cfg.grid)
            reach = reachable(body, h, points)
            if cfg.other is None:
                other, _ = held_posture(body, h, points[reach], typical, cfg.levels)
            else:
                other = np.asarray(cfg.other, dtype=float)
            q, ok = trials.one_hand_postures(body, h, points, other)
            if getattr(ctx.model, "recurrent", False):
                z = self._at_rest(ctx, rows, side, q[ok]).T
            else:
                rec = ctx.collect(trials.resting_problems(ctx.task, body, q[ok]), steps=1, condition=side)
                z = rec.activity[:, rec.onset].T.astype(float)  # (unit, point)
            xy = points[ok]
            fit = stats.planar_fit(xy[:, 0], xy[:, 1], z)
            span = z.max(1, keepdims=True) - z.min(1, keepdims=True)
            rel = (z - z.min(1, keepdims=True)) / np.maximum(span, 1e-12)
            for name in ("a", "b", "c", "r2"):
                rows.per_unit(name, fit[name], side)
            rows.per_unit("range", span[:, 0], side)
            rows.per_unit("saturated", ((rel < 0.1) | (rel > 0.9)).mean(1), side)
            rows.population("points", ok.sum(), side)
            rows.population("reachable", reach.sum(), side)
            rows.population("safe_share", ok.sum() / max(reach.sum(), 1), side)
            held = set(held_joints(body, h))
            for step, k in enumerate(held_effectors(body, h)):
                for place, j in enumerate(body.effectors[k].joints):
                    if j in held:
                        rows.population(HELD_NAMES.get(place, f"held_joint{place}"), other[j], side, step)
            rows.population("mean_r2", fit["r2"].mean(), side)
            moving = list(body.effectors[h].joints)
            rows.population("mean_r2_joints", stats.linear_r2(q[ok][:, moving], z).mean(), side)
            if cfg.figures:
                artifacts.append(self._figure(ctx, side, points, ok, z))
        return ProbeResult(rows, artifacts)

    def _at_rest(self, ctx: ProbeContext, rows, side: str, q: np.ndarray) -> np.ndarray:
        """(point, unit) activity of a recurrent net at rest at postures ``q``; its rows and
        a one-step record of the readings."""
        cfg = self.config
        ctx.model.eval()
        x = ctx.task.encode(ctx.body, q, trials.resting_problems(ctx.task, ctx.body, q))
        z, when, delta = at_rest(ctx.model, x, cfg.rest_tol, cfg.rest_steps)
        met = when > 0
        rows.population("rest_share", met.mean() if len(met) else np.nan, side)
        rows.population("steps_to_rest", when[met].mean() if met.any() else np.nan, side)
        rows.population("rest_delta_max", delta.max() if len(delta) else np.nan, side)
        n, e = len(q), len(ctx.body.effectors)
        ctx.records.append(
            Record(
                activity=z[:, None].astype(np.float32),
                onset=0,
                postures=q[:, None].copy(),
                lengths=np.ones(n, dtype=np.int64),
                outcome=np.full(n, ""),
                condition=np.full(n, side),
                start=q.copy(),
                hands=tips_of(ctx.body, q),
                target=np.full((n, e, 2), np.nan),
                target_pos=np.full(n, np.nan),
                direction=np.full((n, e), np.nan),
                units=ctx.units,
            )
        )
        return z

    def _figure(self, ctx: ProbeContext, side: str, points: np.ndarray, ok: np.ndarray, z: np.ndarray) -> tuple:
        g = self.config.grid
        fig, panels = unit_panels(ctx.units.names(), (1.5, 1.5))
        extent = (points[:, 0].min(), points[:, 0].max(), points[:, 1].min(), points[:, 1].max())
        for u, ax in enumerate(panels):
            ax.set_axis_off()
            full = np.full(g * g, np.nan)
            full[ok] = z[u]
            ax.imshow(full.reshape(g, g), origin="lower", extent=extent, vmin=0, vmax=1, cmap="viridis")
        fig.suptitle(f"posture fields, {side} hand", fontsize=9)
        return ctx.figure(fig, f"posture_field_{side}")


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "posture-field",
            PostureField,
            PostureFieldConfig,
            "Activity vs one hand's workspace position, planar gain-field fit R² (Figs. 12, 34).",
        )
    ]

"""Probe ``posture-field`` (Kettner; Figs. 12, 34): activity as a function of one hand's
workspace position.

Each hand in turn is placed on a ``grid`` × ``grid`` grid over its workspace (the 2nd–98th
percentile box of where that hand is in random-but-hard safe postures), the other arm
held still; grid points out of reach or outside the joint limits (not *reachable*) and
postures that are not safe are left out. The network sees each posture with no target,
and each unit's field is fitted by the planar gain field a + b·x + c·y (``a``, ``b``,
``c``, ``r2``); ``range`` is the field's max − min and ``saturated`` the share of the field
below 0.1 or above 0.9 of the unit's range (a sharply bounded field is mostly saturated
with a narrow edge).

**Held arm.** ``other`` = None (the default) chooses the held arm's posture automatically:
among declared candidates — the mean of the random-but-hard safe postures, then a
``levels`` × ``levels`` grid of the held arm's shoulder and elbow over the joint limits —
the one that keeps the most reachable grid points safe, ties going to the one nearest
(in joint degrees) that mean posture, i.e. the most typical posture that leaves the
workspace free. An explicit ``other`` (4 joint angles; only the held arm's two are used)
overrides it. Per hand: ``reachable`` grid points, ``points`` safe ones fitted,
``safe_share`` = points / reachable, and the held arm's ``held_shoulder`` /
``held_elbow`` (degrees).

**Reading.** A feedforward net is read on its first response to the posture. A recurrent
net (``model.recurrent``) is read *at rest*: stepped on the fixed withheld input from its
initial state until every unit moves less than ``rest_tol`` in one step (at most
``rest_steps`` steps), its activity read at the first step that met the criterion.
``rest_share`` is the share of points that met it (the rest read at the cap),
``steps_to_rest`` the mean steps taken by those, ``rest_delta_max`` the largest last
step over all points.

What the numbers decide: ``r2`` near 1 says a unit's field is planar (a gain field, as
Kettner found); a low ``r2`` with a high ``saturated`` says it is sharply bounded instead.
Either reading covers the workspace the probe saw: a ``safe_share`` well below 1 means the
field was measured on part of it only, and a ``rest_share`` below 1 means some readings
were not at rest; both qualify any verdict drawn from ``mean_r2`` or ``saturated``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import numpy as np
import torch
from pydantic import Field

from callosum.api import Component, ComponentConfig, ProbeContext, ProbeResult, Record, RunShape, hookimpl
from callosum.framework.probes import unit_panels
from callosum.framework.probes.record import HANDS
from callosum.plugins.probes import stats, trials
from callosum.plugins.tasks.sampling import HardSamplerConfig, sample_safe_postures

if TYPE_CHECKING:
    from callosum.api import Body, Network

SIDES: tuple[Literal["left", "right"], ...] = ("left", "right")


class PostureFieldConfig(ComponentConfig):
    hands: tuple[Literal["left", "right"], ...] = Field(SIDES, min_length=1, description="which hands to move")
    grid: int = Field(15, ge=3, description="grid points per workspace axis")
    other: tuple[float, float, float, float] | None = Field(
        None,
        description="posture of the arm held still (degrees; only its own two joints are used); "
        "None: chosen automatically to keep the most grid points safe",
    )
    levels: int = Field(
        9, ge=2, description="automatic held posture: candidate shoulder and elbow angles per joint over the limits"
    )
    rest_tol: float = Field(1e-5, gt=0, description="recurrent nets: at rest when no unit moves this much in a step")
    rest_steps: int = Field(2000, ge=2, description="recurrent nets: most steps taken towards rest")
    figures: bool = True


def reachable(body: Body, side: int, points: np.ndarray) -> np.ndarray:
    """Which ``points`` (m, 2) hand ``side`` reaches within the joint limits."""
    tips = np.zeros((len(points), 2, 2))
    tips[:, side] = points
    return body.hand_ik(tips)[1][:, side]


def held_joints(body: Body, side: int) -> list[int]:
    """The joints of the arm that is held while hand ``side`` moves."""
    return list(body.side_joints["right" if side == 0 else "left"])


def held_posture(body: Body, side: int, points: np.ndarray, typical: np.ndarray, levels: int) -> tuple[np.ndarray, int]:
    """The held arm's posture keeping the most of ``points`` (reachable, (m, 2)) safe while
    hand ``side`` visits them: candidates ``typical`` (4,) and a ``levels``² grid over the
    joint limits; ties to the one nearest ``typical``. Returns (posture (4,), safe count)."""
    joints = held_joints(body, side)
    lo, hi = body.joint_limits
    axis = np.linspace(lo, hi, levels)
    grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    candidates = np.concatenate([typical[joints][None], grid])  # (k, 2)
    q, _ = trials.one_hand_postures(body, side, points, typical)  # (m, 4), the held arm at typical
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
        return None

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg, body = self.config, ctx.body
        rows, artifacts = ctx.rows(), []
        hard = sample_safe_postures(body, 2000, ctx.rng, HardSamplerConfig())
        tips, typical = trials.hands(body, hard), hard.mean(0)
        for side in cfg.hands:
            h = SIDES.index(side)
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
                rec = ctx.collect(trials.resting_problems(ctx.task, q[ok]), steps=1, condition=side)
                z = rec.activity[:, rec.onset].T.astype(float)  # (unit, point)
            xy = points[ok]
            fit = stats.planar_fit(xy[:, 0], xy[:, 1], z)
            span = z.max(1, keepdims=True) - z.min(1, keepdims=True)
            rel = (z - z.min(1, keepdims=True)) / np.maximum(span, 1e-12)
            for name in ("a", "b", "c", "r2"):
                rows.per_unit(name, fit[name], side)
            rows.per_unit("range", span[:, 0], side)
            rows.per_unit("saturated", ((rel < 0.1) | (rel > 0.9)).mean(1), side)
            joints = held_joints(body, h)
            rows.population("points", ok.sum(), side)
            rows.population("reachable", reach.sum(), side)
            rows.population("safe_share", ok.sum() / max(reach.sum(), 1), side)
            rows.population("held_shoulder", other[joints[0]], side)
            rows.population("held_elbow", other[joints[1]], side)
            rows.population("mean_r2", fit["r2"].mean(), side)
            if cfg.figures:
                artifacts.append(self._figure(ctx, side, points, ok, z))
        return ProbeResult(rows, artifacts)

    def _at_rest(self, ctx: ProbeContext, rows, side: str, q: np.ndarray) -> np.ndarray:
        """(point, unit) activity of a recurrent net at rest at postures ``q``; its rows and
        a one-step record of the readings."""
        cfg = self.config
        ctx.model.eval()
        x = ctx.task.encode(ctx.body, q, trials.resting_problems(ctx.task, q))
        z, when, delta = at_rest(ctx.model, x, cfg.rest_tol, cfg.rest_steps)
        met = when > 0
        rows.population("rest_share", met.mean() if len(met) else np.nan, side)
        rows.population("steps_to_rest", when[met].mean() if met.any() else np.nan, side)
        rows.population("rest_delta_max", delta.max() if len(delta) else np.nan, side)
        n = len(q)
        ctx.records.append(
            Record(
                activity=z[:, None].astype(np.float32),
                onset=0,
                postures=q[:, None].copy(),
                lengths=np.ones(n, dtype=np.int64),
                outcome=np.full(n, ""),
                condition=np.full(n, side),
                start=q.copy(),
                hands=ctx.body.forward(q)[:, HANDS],
                target=np.full((n, 2, 2), np.nan),
                target_pos=np.full(n, np.nan),
                direction=np.full((n, 2), np.nan),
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

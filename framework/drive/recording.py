"""Headless Rerun recordings of planned rollouts.

Why: a rollout is easiest to judge by scrubbing it — the arm moving, the goal it was
sent to, how it ended and what the network did on the way. One ``.rrd`` per batch keeps
that reviewable offline (``rerun FILE``) without any viewer in the loop while producing it.
All per-step data goes through ``send_columns`` (one call per entity), never per-step logging.

The file also carries the run it belongs to as recording properties (``run``: key,
label and the resolved config as JSON; ``config``: the config's dotted keys, one value
each) and a blueprint: a grid of 2-D workspace views, one per rollout (body, goal
posture, targets), the outcome log, and one time-series view of activations per layer.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from callosum.framework.store.atomic import atomic_path

if TYPE_CHECKING:
    from callosum.framework.contracts import Body

TIMELINE = "step"
LEFT, TORSO, RIGHT = (66, 135, 245), (150, 150, 150), (245, 110, 66)
EFFECTOR_COLORS = (LEFT, RIGHT, (60, 170, 90), (170, 80, 200))  # per effector, in the body's order (cycled)
GOAL_ALPHA = 70
FLUSH_TIMEOUT_S = 120.0  # a full or stalled disk fails the recording instead of hanging the run
Y_UP = rr.Transform3D(scale=[1.0, -1.0, 1.0])


def segment_sides(body: Body) -> list[str]:
    """Each segment's effector, found from the body's kinematics, not assumed: a segment
    belongs to the effector whose joints move one of its ends, else to the trunk (``""``)."""
    lo, hi = body.joint_limits
    q = np.full((1, body.n_joints), (lo + hi) / 2)
    base = np.asarray(body.forward(q))[0]
    moves = {}
    for effector in body.effectors:
        nudged = q.copy()
        nudged[0, list(effector.joints)] += 1.0
        moves[effector.name] = np.any(np.abs(np.asarray(body.forward(nudged))[0] - base) > 1e-9, axis=-1)
    return [next((side for side, moved in moves.items() if moved[a] or moved[b]), "") for a, b in body.segments]


def effector_color(k: int) -> tuple[int, int, int]:
    """The colour of the body's k-th effector (its segments and its targets)."""
    return EFFECTOR_COLORS[k % len(EFFECTOR_COLORS)]


def _segment_colors(body: Body, alpha: int = 255) -> np.ndarray:
    """One RGBA per segment: its effector's colour, else the trunk's."""
    rgb = {e.name: effector_color(k) for k, e in enumerate(body.effectors)}
    return np.asarray([(*rgb.get(side, TORSO), alpha) for side in segment_sides(body)], dtype=np.uint8)


def _strips(body: Body, q: np.ndarray) -> np.ndarray:
    """Segments of postures (m, n_joints) as 2-point line strips, shape (m, n_segments, 2, 2)."""
    pts = body.forward(q)
    return pts[..., np.asarray(body.segments), :]


def _property_value(value: Any) -> Any:
    """A config value as rerun can store it: numbers, strings and flat lists of one kind
    as they are, anything else (a list of tables, mixed lists) as JSON text."""
    if isinstance(value, (bool, int, float, str)):
        return value
    if (
        isinstance(value, (list, tuple))
        and value
        and len({type(v) for v in value}) == 1
        and isinstance(value[0], (int, float, str))
        and not isinstance(value[0], bool)
    ):
        return list(value)
    return json.dumps(value)


def _flat(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, Mapping):
            out.update(_flat(value, f"{prefix}{key}."))
        elif value is not None:
            out[f"{prefix}{key}"] = _property_value(value)
    return out


def _send_properties(
    rec: rr.RecordingStream, run: str | None, label: str | None, config: Mapping[str, Any] | None
) -> None:
    """The run's key, label and resolved config as recording properties."""
    about = {k: v for k, v in (("key", run), ("label", label)) if v is not None}
    if config is not None:
        about["config"] = json.dumps(config, sort_keys=True)
    if about:
        rec.send_property("run", rr.AnyValues(**about))  # type: ignore[arg-type]  # mypy: a key could be drop_untyped_nones
    if config:
        rec.send_property("config", rr.AnyValues(**_flat(config)))
    if run is not None or label is not None:
        rec.send_recording_name(" ".join(filter(None, [label, f"({run[:8]})" if run else None])))


def _present(targets: np.ndarray) -> np.ndarray:
    """Indices of the targets (m, 2) that are there: a NaN point is an absent target."""
    return np.flatnonzero(np.isfinite(targets).all(axis=-1))


def _bounds(body: Body, trajectories: np.ndarray, goals: np.ndarray, targets: np.ndarray | None) -> rrb.VisualBounds2D:
    """One fixed workspace window for every rollout view, holding every posture and target
    (in the mirrored, y-up frame the leaves are drawn in)."""
    q = trajectories.reshape(-1, trajectories.shape[-1])
    q = np.concatenate([q[np.isfinite(q).all(axis=1)], goals[np.isfinite(goals).all(axis=1)]])
    pts = np.asarray(body.forward(q), dtype=float).reshape(-1, 2)
    if targets is not None:
        pts = np.concatenate([pts, np.asarray(targets, dtype=float).reshape(-1, 2)])
    pts = pts[np.isfinite(pts).all(axis=1)]
    if not len(pts):
        return rrb.VisualBounds2D(x_range=[-1.0, 1.0], y_range=[-1.0, 1.0])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.1 * float(np.max(hi - lo)) + 0.05
    return rrb.VisualBounds2D(x_range=[lo[0] - pad, hi[0] + pad], y_range=[-hi[1] - pad, -lo[1] + pad])


def rollout_blueprint(
    n: int, outcomes: Sequence[str], layers: Sequence[str], bounds: rrb.VisualBounds2D | None = None
) -> rrb.Blueprint:
    """The recording's default layout: the rollouts' workspaces in a grid (body, goal,
    targets; each titled by its outcome) beside the outcome log and one tab of
    activation time series per layer (every recorded rollout's units of that layer)."""
    views = [
        rrb.Spatial2DView(
            origin=f"/rollouts/{i:03d}",
            name=f"{i:03d} {outcomes[i]}",
            contents=["+ $origin/body", "+ $origin/goal", "+ $origin/targets"],
            visual_bounds=bounds,
        )
        for i in range(n)
    ]
    side: list[Any] = [rrb.TextLogView(origin="/rollouts", name="outcomes")]
    if layers:
        side.append(
            rrb.Tabs(
                *[
                    rrb.TimeSeriesView(
                        origin="/rollouts",
                        name=f"activations {layer}",
                        contents=[f"+ /rollouts/{i:03d}/activations/{layer}/**" for i in range(n)],
                    )
                    for layer in layers
                ]
            )
        )
    grid = rrb.Grid(*views, grid_columns=max(1, math.ceil(math.sqrt(n))), name="rollouts")
    return rrb.Blueprint(
        rrb.Horizontal(grid, rrb.Vertical(*side, row_shares=[1, 3][: len(side)]), column_shares=[3, 2]),
        collapse_panels=True,
    )


def record_rollouts(
    path: Path,
    body: Body,
    trajectories: np.ndarray,
    lengths: np.ndarray,
    goals: np.ndarray,
    outcomes: Sequence[str],
    *,
    targets: np.ndarray | None = None,
    activations: Mapping[str, np.ndarray] | None = None,
    run: str | None = None,
    label: str | None = None,
    config: Mapping[str, Any] | None = None,
    application_id: str = "callosum",
) -> Path:
    """Write rollouts to ``path`` (.rrd) under ``rollouts/{i:03d}/`` and return ``path``.

    trajectories (n, T, n_joints) degrees, NaN beyond lengths[i]; goals (n, n_joints); outcomes n strings;
    targets optional (n, k, 2) points, NaN where a target is absent (not drawn: a rollout
    without any target has no ``targets`` entity); activations optional {layer: (n, T, units)};
    ``run``, ``label`` and ``config`` (the resolved config) become recording properties.
    The file appears atomically: written to a temp file next to it, then renamed. The
    encoded recording is written by Python, so that a full disk raises instead of
    leaving a truncated file (rerun's file sink only logs its write errors), and the
    encoder is waited on for at most ``FLUSH_TIMEOUT_S`` (rerun's default is forever).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    trajectories = np.asarray(trajectories, dtype=float)
    lengths = np.asarray(lengths, dtype=int)
    goals = np.asarray(goals, dtype=float)
    n = trajectories.shape[0]
    if not (len(lengths) == len(goals) == len(outcomes) == n):
        raise ValueError("trajectories, lengths, goals and outcomes must agree on n")
    if targets is not None:
        targets = np.asarray(targets, dtype=float)
        if targets.ndim != 3 or len(targets) != n or targets.shape[-1] != 2:
            raise ValueError(f"targets must be (n, k, 2) points (got shape {targets.shape})")
    n_seg = len(body.segments)
    colors, goal_colors = _segment_colors(body), _segment_colors(body, GOAL_ALPHA)

    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(application_id)
        stream = rec.binary_stream()  # type: ignore[misc]  # rerun binds a module function; not rec.save(): its file sink only logs a failed write
        _send_properties(rec, run, label, config)
        for i in range(n):
            p, L = f"rollouts/{i:03d}", int(lengths[i])
            shown = _present(targets[i]) if targets is not None else np.array([], dtype=int)
            # 2-D views ignore ViewCoordinates (rerun #1387) and draw y down: mirror each leaf.
            for leaf in ("body", "goal") + (("targets",) if len(shown) else ()):
                rec.log(f"{p}/{leaf}", Y_UP, static=True)
            steps = rr.TimeColumn(TIMELINE, sequence=np.arange(L))
            if L > 0:
                strips = _strips(body, trajectories[i, :L]).reshape(L * n_seg, 2, 2)
                rec.send_columns(
                    f"{p}/body",
                    indexes=[steps],
                    columns=rr.LineStrips2D.columns(strips=strips, colors=np.tile(colors, (L, 1))).partition(
                        np.full(L, n_seg)
                    ),
                )
            rec.log(f"{p}/body", rr.LineStrips2D.from_fields(radii=[0.03]), static=True)
            rec.log(f"{p}/goal", rr.LineStrips2D(_strips(body, goals[i]), colors=goal_colors, radii=0.03), static=True)
            rec.log(f"{p}/outcome", rr.TextDocument(f"rollout {i}: {outcomes[i]} after {L} steps"), static=True)
            if L > 0:
                level = "INFO" if outcomes[i] == "reached" else "WARN"
                rec.send_columns(
                    f"{p}/events",
                    indexes=[rr.TimeColumn(TIMELINE, sequence=[L - 1])],
                    columns=rr.TextLog.columns(text=[str(outcomes[i])], level=[level]),
                )
            if len(shown):  # absent targets are left out, not drawn off-screen
                assert targets is not None  # shown is empty without targets
                rec.log(
                    f"{p}/targets",
                    rr.Points2D(targets[i, shown], radii=0.05, colors=[effector_color(int(j)) for j in shown]),
                    static=True,
                )
            for layer, acts in (activations or {}).items():
                acts = np.asarray(acts, dtype=float)[i, :L]
                for u in range(acts.shape[-1] if L > 0 else 0):
                    rec.send_columns(
                        f"{p}/activations/{layer}/{u}", indexes=[steps], columns=rr.Scalars.columns(scalars=acts[:, u])
                    )
        rec.send_blueprint(
            rollout_blueprint(n, outcomes, list(activations or ()), _bounds(body, trajectories, goals, targets))
        )
        data = stream.read(flush=True, flush_timeout_sec=FLUSH_TIMEOUT_S) or b""
        rec.disconnect()
        with open(tmp, "wb") as fh:  # a full disk raises here, and the run fails
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return path

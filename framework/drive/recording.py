"""Headless Rerun recordings of planned rollouts.

Why: a rollout is easiest to judge by scrubbing it — the arm moving, the goal it was
sent to, how it ended and what the network did on the way. One ``.rrd`` per batch keeps
that reviewable offline (``rerun FILE``) without any viewer in the loop while producing it.
All per-step data goes through ``send_columns`` (one call per entity), never per-step logging.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING
from pathlib import Path

import numpy as np
import rerun as rr

from callosum.framework.store.atomic import atomic_path

if TYPE_CHECKING:
    from callosum.framework.contracts import Body

TIMELINE = "step"
LEFT, TORSO, RIGHT = (66, 135, 245), (150, 150, 150), (245, 110, 66)
GOAL_ALPHA = 70
FLUSH_TIMEOUT_S = 120.0  # a full or stalled disk fails the recording instead of hanging the run
Y_UP = rr.Transform3D(scale=[1.0, -1.0, 1.0])


def _segment_colors(segments: Sequence[tuple[int, int]], alpha: int = 255) -> np.ndarray:
    """One RGBA per segment: left arm (touches A/B), right arm (touches E/F), else torso."""
    out = []
    for a, b in segments:
        rgb = LEFT if min(a, b) < 2 else RIGHT if max(a, b) > 3 else TORSO
        out.append((*rgb, alpha))
    return np.asarray(out, dtype=np.uint8)


def _strips(body: Body, q: np.ndarray) -> np.ndarray:
    """Segments of postures (m, 4) as 2-point line strips, shape (m, n_segments, 2, 2)."""
    pts = body.forward(q)
    return pts[..., np.asarray(body.segments), :]


def record_rollouts(path: Path, body: Body, trajectories: np.ndarray, lengths: np.ndarray, goals: np.ndarray,
                    outcomes: Sequence[str], *, targets: np.ndarray | None = None,
                    activations: Mapping[str, np.ndarray] | None = None,
                    application_id: str = "callosum") -> Path:
    """Write rollouts to ``path`` (.rrd) under ``rollouts/{i:03d}/`` and return ``path``.

    trajectories (n, T, 4) degrees, NaN beyond lengths[i]; goals (n, 4); outcomes n strings;
    targets optional (n, k, 2) points; activations optional {layer: (n, T, units)}.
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
    n_seg = len(body.segments)
    colors, goal_colors = _segment_colors(body.segments), _segment_colors(body.segments, GOAL_ALPHA)

    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(application_id)
        stream = rec.binary_stream()  # not rec.save(): its file sink only logs a failed write
        for i in range(n):
            p, L = f"rollouts/{i:03d}", int(lengths[i])
            # 2-D views ignore ViewCoordinates (rerun #1387) and draw y down: mirror each leaf.
            for leaf in ("body", "goal") + (("targets",) if targets is not None else ()):
                rec.log(f"{p}/{leaf}", Y_UP, static=True)
            steps = rr.TimeColumn(TIMELINE, sequence=np.arange(L))
            if L > 0:
                strips = _strips(body, trajectories[i, :L]).reshape(L * n_seg, 2, 2)
                rec.send_columns(f"{p}/body", indexes=[steps], columns=rr.LineStrips2D.columns(
                    strips=strips, colors=np.tile(colors, (L, 1))).partition(np.full(L, n_seg)))
            rec.log(f"{p}/body", rr.LineStrips2D.from_fields(radii=[0.03]), static=True)
            rec.log(f"{p}/goal", rr.LineStrips2D(_strips(body, goals[i]), colors=goal_colors,
                                                 radii=0.03), static=True)
            rec.log(f"{p}/outcome", rr.TextDocument(f"rollout {i}: {outcomes[i]} after {L} steps"),
                    static=True)
            if L > 0:
                level = "INFO" if outcomes[i] == "reached" else "WARN"
                rec.send_columns(f"{p}/events", indexes=[rr.TimeColumn(TIMELINE, sequence=[L - 1])],
                                 columns=rr.TextLog.columns(text=[str(outcomes[i])], level=[level]))
            if targets is not None:
                rec.log(f"{p}/targets", rr.Points2D(np.asarray(targets[i], dtype=float), radii=0.05),
                        static=True)
            for layer, acts in (activations or {}).items():
                acts = np.asarray(acts, dtype=float)[i, :L]
                for u in range(acts.shape[-1] if L > 0 else 0):
                    rec.send_columns(f"{p}/activations/{layer}/{u}", indexes=[steps],
                                     columns=rr.Scalars.columns(scalars=acts[:, u]))
        data = stream.read(flush=True, flush_timeout_sec=FLUSH_TIMEOUT_S) or b""
        rec.disconnect()
        with open(tmp, "wb") as fh:  # a full disk raises here, and the run fails
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return path

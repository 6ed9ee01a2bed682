"""Driving the body with a trained network (eq. 2), vectorised over a batch of tasks.

q(t+1) = q(t) + η·out/|out| if |out| > η, else q(t) + out. A trajectory ends when it
reaches its goal, leaves the joint limits or stops (|out| < ``stop``), or when the step
budget runs out; collisions are left to :func:`framework.scoring.score`, which checks
every step continuously, exactly as it does for planners. A recurrent network first
settles for ``settle`` steps at the start posture with the target withheld (§4.7).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import torch

from framework.configs import RolloutConfig
from framework.networks import Network
from framework.scoring import Scores, score
from framework.trajectories import Trajectories


def _rows(problems: Mapping[str, np.ndarray], rows: slice) -> dict[str, np.ndarray]:
    return {k: v[rows] for k, v in problems.items()}


@torch.no_grad()
def drive(
    model: Network, body: Any, task: Any, problems: Mapping[str, np.ndarray], cfg: RolloutConfig,
    keep_hidden: int = 0, settle: int = 0,
) -> tuple[Trajectories, dict[str, np.ndarray]]:
    """Roll the network out on every problem; also return the hidden activations of the
    first ``keep_hidden`` trajectories, {layer: (k, T, units)}, for recordings (the
    movement steps; the settle steps before them are not kept)."""
    model.eval()
    start = np.asarray(problems["start"], dtype=float)
    n, budget = len(start), cfg.max_steps
    postures = np.full((n, budget + 1, 4), np.nan)
    postures[:, 0] = start
    q = start.copy()
    lengths = np.ones(n, dtype=np.int64)
    active = np.ones(n, dtype=bool)
    hidden: dict[str, list[np.ndarray]] = {}
    state = model.initial_state(n)
    resting = torch.from_numpy(task.encode(start, task.withheld(problems), body).astype(np.float32)) if settle else None
    for _ in range(settle):
        _, state, _ = model.step(resting, state)
    for t in range(budget):
        x = torch.from_numpy(task.encode(q, problems, body).astype(np.float32))
        out, state, layers = model.step(x, state)
        for name, act in layers.items():
            hidden.setdefault(name, []).append(act[:keep_hidden].numpy().copy())
        move = model.degrees(out).double().numpy()
        size = np.linalg.norm(move, axis=1, keepdims=True)
        move = np.where(size > cfg.eta, cfg.eta * move / np.maximum(size, 1e-300), move)
        stopped = size[:, 0] < cfg.stop
        go = active & ~stopped
        q = np.where(go[:, None], q + move, q)
        postures[go, t + 1] = q[go]
        lengths[go] = t + 2
        done = ~body.in_bounds(q) | task.reached(body, q, problems)
        active = go & ~done
        if not active.any():
            break
    width = int(lengths.max())
    acts = {k: _pad_steps(np.stack(v, axis=1), width) for k, v in hidden.items()} if keep_hidden else {}
    return Trajectories(postures[:, :width], lengths, budget), acts


def _pad_steps(acts: np.ndarray, width: int) -> np.ndarray:
    """Activations (k, steps, units) cut or NaN-padded to the postures' ``width``: a
    trajectory that used its whole budget has one more posture than network steps."""
    if acts.shape[1] >= width:
        return acts[:, :width]
    return np.concatenate([acts, np.full((acts.shape[0], width - acts.shape[1], acts.shape[2]), np.nan)], axis=1)


@dataclass
class Evaluation:
    """Scores, final postures and step counts of every task; the first chunk's
    trajectories and hidden activations (enough for recordings)."""

    scores: Scores
    finals: np.ndarray
    steps: np.ndarray
    first: Trajectories
    hidden: dict[str, np.ndarray]
    mean_step: np.ndarray  # the mean movement vector: Δq per step over all steps of all tasks (degrees)


def evaluate(
    model: Network, body: Any, task: Any, problems: Mapping[str, np.ndarray], cfg: RolloutConfig,
    keep_hidden: int = 0, settle: int = 0,
) -> Evaluation:
    """Drive and score in chunks of ``cfg.chunk`` tasks (bounds the trajectory buffers)."""
    n = len(problems["start"])
    parts: list[tuple[Scores, np.ndarray, np.ndarray]] = []
    first: tuple[Trajectories, dict[str, np.ndarray]] | None = None
    moved, moves = np.zeros(np.shape(problems["start"])[-1]), 0
    for lo in range(0, n, cfg.chunk):
        rows = _rows(problems, slice(lo, lo + cfg.chunk))
        traj, acts = drive(model, body, task, rows, cfg, keep_hidden if lo == 0 else 0, settle)
        parts.append((score(body, task, rows, traj), traj.final(), traj.steps))
        step = np.diff(traj.postures, axis=1)
        real = np.isfinite(step[..., 0])
        moved, moves = moved + step[real].sum(axis=0), moves + int(real.sum())
        if first is None:
            first = (traj, acts)
    assert first is not None
    scores = Scores(*(np.concatenate([getattr(p[0], f) for p in parts]) for f in Scores.__dataclass_fields__))
    return Evaluation(scores, np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts]), *first,
                      mean_step=moved / max(moves, 1))

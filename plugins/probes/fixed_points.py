"""Probe ``fixed-points`` (beyond the dissertation; §4.7's attractors).

For a recurrent net held at a posture with a fixed input — ``withheld`` (the start
posture, no target: what it settles on), ``target`` (the start posture, target shown)
or ``goal`` (the goal posture, target shown, for tasks with goal postures) — find fixed
points of h ↦ F(x, h) = σ(b + W_in x + W_rec h) by batched minimisation of
½‖F(h) − h‖² from ``inits`` initial states (half visited states of real rollouts, half
uniform), as FixedPointFinder does; keep those below ``tolerance``, deduplicate within
``dedupe``, and classify each by the eigenvalues of its Jacobian diag(F(1 − F))·W_rec:
stable (all |λ| < 1), unstable (all > 1) or saddle. Related to behaviour: the distance
from the settled state to the nearest stable fixed point, and the movement the network
outputs there (|Δq| in degrees; below the rollout's stop threshold the arm rests).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from pydantic import Field

from callosum.framework import hookimpl
from callosum.framework.components import Component, ComponentConfig
from callosum.framework.probes import ProbeContext, ProbeResult, RunShape
from callosum.plugins.probes import trials

Input = Literal["withheld", "target", "goal"]
CLASSES = ("stable", "saddle", "unstable")


class FixedPointsConfig(ComponentConfig):
    inputs: tuple[Input, ...] = Field(("withheld", "target", "goal"), min_length=1)
    problems: int = Field(4, ge=1, description="evaluation problems (postures and targets) examined")
    inits: int = Field(256, ge=2, description="initial states per input")
    iterations: int = Field(800, ge=1, description="Adam steps of the minimisation")
    lr: float = Field(0.02, gt=0)
    tolerance: float = Field(1e-7, gt=0, description="accept q = ½‖F(h) − h‖² below this")
    dedupe: float = Field(1e-3, gt=0, description="fixed points closer than this (Euclidean) are one")


def fixed_map(model: torch.nn.Module, x: torch.Tensor) -> tuple:
    """F(h) for inputs x (B, n_inputs) from the network's assembled matrices."""
    m = model.matrices()  # type: ignore[operator]  # nn.Module types attributes as Tensor | Module; unfit() checks matrices
    w = m["w_rec"] if m["w_comm"] is None else m["w_rec"] + m["w_comm"]
    drive = m["b_hidden"] + x @ m["w_in"].T
    return (lambda h: torch.sigmoid(drive + h @ w.T)), w, m


def minimise(
    model: torch.nn.Module, x: torch.Tensor, h0: torch.Tensor, cfg: FixedPointsConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """Minimise q(h) = ½‖F(x, h) − h‖² for every row (input x[i], start h0[i]) at once."""
    with torch.no_grad():
        F, _, _ = fixed_map(model, x)
    h = h0.clone().requires_grad_(True)
    opt = torch.optim.Adam([h], lr=cfg.lr)
    for _ in range(cfg.iterations):
        opt.zero_grad()
        (0.5 * ((F(h) - h) ** 2).sum(-1)).sum().backward()
        opt.step()
    with torch.no_grad():
        return h.detach(), 0.5 * ((F(h) - h) ** 2).sum(-1)


def classify(model: torch.nn.Module, x: torch.Tensor, points: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Class index (CLASSES) and spectral radius of fixed points of one input x (n_inputs,)."""
    if not len(points):
        return np.zeros(0, dtype=int), np.zeros(0)
    with torch.no_grad():
        F, w, _ = fixed_map(model, x[None])
        f = F(points)
        eig = np.abs(np.linalg.eigvals(((f * (1 - f))[:, :, None] * w[None]).double().numpy()))
    cls = np.where(eig.max(1) < 1, 0, np.where(eig.min(1) > 1, 2, 1))
    return cls, eig.max(1)


def dedupe(points: torch.Tensor, tol: float) -> torch.Tensor:
    """Indices keeping the first of every group of points within ``tol`` of an earlier one."""
    if not len(points):
        return torch.zeros(0, dtype=torch.long)
    d = torch.cdist(points, points)
    earlier = torch.triu(d < tol, diagonal=1).any(0)
    return torch.nonzero(~earlier).ravel()


class FixedPoints:
    def __init__(self, config: FixedPointsConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        if not shape.recurrent or not hasattr(shape.network, "matrices"):
            return "fixed points need a recurrent network"
        return None

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg = self.config
        problems = ctx.problems(cfg.problems)
        rec = ctx.collect(problems)
        visited = rec.activity.reshape(-1, rec.activity.shape[-1])
        visited = visited[np.isfinite(visited).all(1)]
        goals = ctx.task.goal_postures(ctx.body, problems)
        start = np.asarray(problems["start"], dtype=float)
        settled = rec.activity[:, rec.onset - 1] if rec.onset else None
        inputs = {
            "withheld": ctx.task.encode(ctx.body, start, trials.resting_problems(ctx.task, start)),
            "target": ctx.task.encode(ctx.body, start, problems),
            "goal": ctx.task.encode(ctx.body, np.nan_to_num(goals), problems),
        }
        rows = ctx.rows()
        _, _, m = fixed_map(ctx.model, torch.zeros(1, ctx.task.n_inputs))
        k = cfg.inits
        for name in cfg.inputs:
            rowsel = np.flatnonzero(np.isfinite(goals).all(1)) if name == "goal" else np.arange(len(start))
            if not len(rowsel):
                continue
            x = torch.as_tensor(np.repeat(inputs[name][rowsel], k, 0), dtype=torch.float32)
            h0 = np.concatenate(
                [
                    visited[ctx.rng.integers(0, len(visited), (len(rowsel), k // 2))],
                    ctx.rng.random((len(rowsel), k - k // 2, visited.shape[1])),
                ],
                1,
            )
            h, q = minimise(ctx.model, x, torch.as_tensor(h0.reshape(-1, h0.shape[-1]), dtype=torch.float32), cfg)
            for j, i in enumerate(rowsel):  # per problem: dedupe and classify its own points
                hi, qi = h[j * k : (j + 1) * k], q[j * k : (j + 1) * k]
                good = hi[qi < cfg.tolerance]
                points = good[dedupe(good, cfg.dedupe)]
                cls, radius = classify(ctx.model, x[j * k], points)
                for c, label in enumerate(CLASSES):
                    rows.population(f"n_{label}", (cls == c).sum(), name, i)
                rows.population("max_radius", radius.max(initial=np.nan), name, i)
                stable = points[torch.as_tensor(cls == 0)]
                if not len(stable):
                    continue
                with torch.no_grad():
                    move = ctx.model.degrees(stable @ m["w_out"].T + m["b_out"]).norm(dim=-1).numpy()
                rows.population("stable_out_deg_min", move.min(), name, i)
                if settled is not None and name == "withheld":
                    dist = np.linalg.norm(stable.numpy() - settled[i], axis=1)
                    rows.population("settled_distance", dist.min(), name, i)
                    rows.population("settled_out_deg", move[dist.argmin()], name, i)
        return ProbeResult(rows)


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "fixed-points",
            FixedPoints,
            FixedPointsConfig,
            "Fixed points of the recurrent dynamics per input, classed by Jacobian eigenvalues (§4.7).",
        )
    ]

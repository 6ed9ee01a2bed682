"""Probe ``fixed-points`` (beyond the dissertation; §4.7's attractors).

For a recurrent net held at a posture with a fixed input — ``withheld`` (the start
posture, no target: what it settles on), ``target`` (the start posture, target shown)
or ``goal`` (the goal posture, target shown, for tasks with goal postures) — find the
fixed points of h ↦ F(x, h) = σ(b + W_in x + W_rec h). The network must say what F is:
capability ``matrices`` of the network contract (``matrices()``,
:class:`callosum.api.LogisticRecurrentNetwork`); ``unfit`` names it when it is missing.

The steps are :mod:`callosum.plugins.probes.fixed_point_search`'s, on this map:

1. **Search** (float32, batched, as FixedPointFinder does): Adam on ½‖F(h) − h‖² from
   ``inits`` starts per input (half states visited in real rollouts, half uniform).
   Starts that come below ``tolerance`` are candidates.
2. **Polish** (float64): damped Newton on F(h) − h = 0, every candidate at once, until
   the residual ‖F(h) − h‖∞ is below ``residual`` (near machine precision). A
   candidate that does not get there is dropped: what is kept is a fixed point, not a
   slow point.
3. **Merge**: each polished point's distance to the true fixed point is bounded, to first
   order, by e = ‖F(h) − h‖₂ / σ_min(I − J) (J the Jacobian there); two points are one
   when they lie within ``merge`` × (e₁ + e₂), and never closer than MERGE_FLOOR apart.
   The adaptive Adam stop (q < tolerance) leaves copies 1e-4 … 1e-2 apart near a
   spectral radius of 1, so merging unpolished points by a fixed distance counts one
   point many times.
4. **Classify** by the eigenvalues of J = diag(F(1 − F))·W_rec at the polished point:
   stable (all |λ| < 1), unstable (all > 1) or saddle.

Rows per input × problem: ``n_stable``, ``n_saddle``, ``n_unstable``, ``max_radius``
(the largest spectral radius among the points; the map always has a fixed point, so it
is finite whenever the search found one), ``max_residual``; per point (condition
``input:problem``, step = point index) its ``residual``, ``radius``, ``class`` (index into
CLASSES) and ``error_bound``. Related to behaviour: the distance from the settled state
to the nearest stable point (``settled_distance``) and the movement the network outputs
there (``stable_out_deg_min``, ``settled_out_deg``; |Δq| in degrees: below the rollout's
stop threshold the arm rests). The points themselves go to ``fixed_points.npz``
(``h``, ``input``, ``problem``, ``class``, ``residual``, ``radius``).

What it decides: how many fixed points of each kind the dynamics has at that input, to
the polish's precision; it cannot prove that no point was missed (the search is from
finitely many starts), which ``bench/fixed_points_check.py`` checks with an independent
exhaustive float64 search on a trained run.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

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
    hookimpl,
    missing_capability,
)
from callosum.plugins.probes import fixed_point_search as search
from callosum.plugins.probes import trials
from callosum.plugins.probes.fixed_point_search import CLASSES as CLASSES  # the classes, re-exported
from callosum.plugins.probes.fixed_point_search import merge as merge

if TYPE_CHECKING:
    from callosum.api import Problems

Input = Literal["withheld", "target", "goal"]


class FixedPointsConfig(ProbeConfig):
    inputs: tuple[Input, ...] = Field(("withheld", "target", "goal"), min_length=1)
    problems: int = Field(4, ge=1, description="evaluation problems (postures and targets) examined")
    inits: int = Field(256, ge=2, description="initial states per input")
    iterations: int = Field(800, ge=1, description="Adam steps of the search")
    lr: float = Field(0.02, gt=0)
    tolerance: float = Field(1e-5, gt=0, description="search: q = ½‖F(h) − h‖² below this is polished")
    newton: int = Field(60, ge=1, description="polish: most float64 Newton steps")
    residual: float = Field(1e-12, gt=0, description="polish: keep points with ‖F(h) − h‖∞ below this")
    merge: float = Field(10.0, gt=0, description="merge points within this many times their error bounds")


def matrices64(model: Any) -> dict[str, np.ndarray]:
    """The network's recurrence in float64: w_in, w (recurrent + commissure), b, w_out, b_out."""
    with torch.no_grad():
        m = model.matrices()
        w = m["w_rec"] if m["w_comm"] is None else m["w_rec"] + m["w_comm"]
        return {
            "w_in": m["w_in"].double().numpy(),
            "w": w.double().numpy(),
            "b": m["b_hidden"].double().numpy(),
            "w_out": m["w_out"].double().numpy(),
            "b_out": m["b_out"].double().numpy(),
        }


def sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))  # no overflow for large |z|


def residuals(drive: np.ndarray, w: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """F(h) − h and F(h) for rows h (B, n) with per-row drives (B, n)."""
    f = sigmoid(drive + h @ w.T)
    return f - h, f


def jacobians(f: np.ndarray, w: np.ndarray) -> np.ndarray:
    """J = diag(F(1 − F))·W at each row (B, n, n)."""
    return (f * (1 - f))[:, :, None] * w[None]


def logistic(drive: np.ndarray, w: np.ndarray) -> tuple[search.Residual, search.Jacobian]:
    """F(h) − h and J on rows of the batch whose drives are ``drive`` (B, n)."""
    return (
        lambda rows, h: residuals(drive[rows], w, h)[0],
        lambda rows, h: jacobians(residuals(drive[rows], w, h)[1], w),
    )


def newton_polish(
    drive: np.ndarray, w: np.ndarray, h: np.ndarray, steps: int, tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~callosum.plugins.probes.fixed_point_search.newton_polish` on F(h) − h = 0."""
    return search.newton_polish(*logistic(drive, w), h, steps, tol)


def error_bounds(drive: np.ndarray, w: np.ndarray, h: np.ndarray) -> np.ndarray:
    """First-order bound on each point's distance to the true fixed point:
    ‖F(h) − h‖₂ / σ_min(I − J)."""
    return search.error_bounds(*logistic(drive, w), np.arange(len(h)), h)


def fixed_points_of(model: Any, x: np.ndarray, h0: np.ndarray, cfg: FixedPointsConfig) -> list[dict[str, np.ndarray]]:
    """Fixed points for each input row x[i] (P, n_inputs) from its starts h0[i] (P, k, n):
    per input the merged polished points ``h`` with ``class``, ``radius``, ``residual``
    and ``error_bound``. The search is in float32, on the network's own matrices."""
    p, k, n = h0.shape
    m = matrices64(model)
    with torch.no_grad():
        m32 = model.matrices()
        w32 = m32["w_rec"] if m32["w_comm"] is None else m32["w_rec"] + m32["w_comm"]
        drive32 = m32["b_hidden"] + torch.as_tensor(np.repeat(x, k, 0), dtype=torch.float32) @ m32["w_in"].T
    drive = m["b"] + np.repeat(x, k, 0).astype(np.float64) @ m["w_in"].T
    fmap = search.Map(lambda h: torch.sigmoid(drive32 + h @ w32.T), *logistic(drive, m["w"]))
    found = search.find(fmap, h0.reshape(-1, n).astype(np.float32), np.repeat(np.arange(p), k), cfg)
    return [{"h": f["x"]} | {key: f[key] for key in ("class", "radius", "residual", "error_bound")} for f in found]


def held_inputs(
    ctx: ProbeContext, problems: Problems, names: tuple[str, ...]
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{input name: (problem rows, encoded inputs)} of the inputs the net is held at;
    ``goal`` only on the problems that have a goal posture."""
    goals = ctx.task.goal_postures(ctx.body, problems)
    start = np.asarray(problems["start"], dtype=float)
    encoded = {
        "withheld": lambda: ctx.task.encode(ctx.body, start, trials.resting_problems(ctx.task, ctx.body, start)),
        "target": lambda: ctx.task.encode(ctx.body, start, problems),
        "goal": lambda: ctx.task.encode(ctx.body, np.nan_to_num(goals), problems),
    }
    out = {}
    for name in names:
        rowsel = np.flatnonzero(np.isfinite(goals).all(1)) if name == "goal" else np.arange(len(start))
        if len(rowsel):
            out[name] = (rowsel, encoded[name]()[rowsel])
    return out


class FixedPoints:
    def __init__(self, config: FixedPointsConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        if not shape.recurrent:
            return "fixed points need a recurrent network"
        return missing_capability(shape.network, "matrices")

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg = self.config
        problems = ctx.problems(cfg.problems)
        rec = ctx.collect(problems)
        visited = rec.activity.reshape(-1, rec.activity.shape[-1])
        visited = visited[np.isfinite(visited).all(1)]
        settled = rec.activity[:, rec.onset - 1] if rec.onset else None
        rows, m = ctx.rows(), matrices64(ctx.model)
        k, saved = cfg.inits, []
        for name, (rowsel, x) in held_inputs(ctx, problems, cfg.inputs).items():
            h0 = np.concatenate(
                [
                    visited[ctx.rng.integers(0, len(visited), (len(rowsel), k // 2))],
                    ctx.rng.random((len(rowsel), k - k // 2, visited.shape[1])),
                ],
                1,
            )
            found = fixed_points_of(ctx.model, x, h0, cfg)
            for i, points in zip(rowsel, found):
                self._rows(rows, m, name, int(i), points, None if settled is None else settled[i], ctx)
                saved.append((name, int(i), points))
        return ProbeResult(rows, [self._save(ctx, saved)])

    def _rows(
        self,
        rows: Rows,
        m: dict[str, np.ndarray],
        name: str,
        i: int,
        points: dict[str, np.ndarray],
        settled: np.ndarray | None,
        ctx: ProbeContext,
    ) -> None:
        cls = points["class"]
        search.point_rows(rows, points, name, i)
        if not len(cls):
            return
        stable = points["h"][cls == 0]
        if not len(stable):
            return
        out = torch.as_tensor(stable @ m["w_out"].T + m["b_out"], dtype=torch.float64)
        move = ctx.model.degrees(out).norm(dim=-1).numpy()
        rows.population("stable_out_deg_min", move.min(), name, i)
        if settled is not None and name == "withheld":
            dist = np.linalg.norm(stable - settled[None].astype(np.float64), axis=1)
            rows.population("settled_distance", dist.min(), name, i)
            rows.population("settled_out_deg", move[dist.argmin()], name, i)

    def _save(self, ctx: ProbeContext, saved: list[tuple[str, int, dict[str, np.ndarray]]]) -> tuple[str, Path]:
        """Every fixed point found, for checks and replots (``fixed_points.npz``)."""
        width = len(ctx.units)
        cat = lambda key, empty: np.concatenate([p[key] for _, _, p in saved]) if saved else empty  # noqa: E731
        arrays: dict[str, np.ndarray] = {
            "h": cat("h", np.zeros((0, width))),
            "class": cat("class", np.zeros(0, dtype=int)),
            "radius": cat("radius", np.zeros(0)),
            "residual": cat("residual", np.zeros(0)),
            "input": np.concatenate([np.full(len(p["class"]), n) for n, _, p in saved]) if saved else np.zeros(0, str),
            "problem": np.concatenate([np.full(len(p["class"]), i) for _, i, p in saved]) if saved else np.zeros(0),
        }
        return "fixed_points", search.save_points(ctx.path("fixed_points.npz"), arrays)


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "fixed-points",
            FixedPoints,
            FixedPointsConfig,
            "Fixed points of the recurrent dynamics per input, Newton-polished, classed by Jacobian eigenvalues (§4.7).",
        )
    ]

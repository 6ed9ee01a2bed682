"""Finding the fixed points of a batched map x ↦ F(x), shared by the fixed-point probes.

The map is given by three callables over rows of a batch (each row its own map: a
problem, an input), so that one search covers many maps at once:

- ``search(x)``: F on the whole batch (torch, (B, n), any dtype): what Adam descends on;
- ``residual(rows, x)``: F(x) − x in float64 numpy for x (..., len(rows), n), the rows of
  the batch that x's last-but-one axis stands for;
- ``jacobian(rows, x)``: J = ∂F/∂x at x (len(rows), n) → (len(rows), n, n).

:func:`torch_map` builds all three from one float64 torch function ``f(rows, x)``, its
Jacobian by batched reverse mode (one backward pass with one-hot cotangents, what
``torch.func.vmap(jacrev(f))`` computes; this way also through autograd Functions with
hand-written backward passes, which torch.func cannot trace).

The steps (:func:`find`), as FixedPointFinder does them:

1. **Search**: Adam on q = ½‖F(x) − x‖² from every start at once; a start that ends
   below ``tolerance`` is a candidate.
2. **Polish** (:func:`newton_polish`, float64): damped Newton on F(x) − x = 0 until
   ‖F(x) − x‖∞ is below ``residual`` (near machine precision); a candidate that does not
   get there is dropped: what is kept is a fixed point, not a slow point.
3. **Merge** (:func:`merge`): a polished point's distance to the true fixed point is
   bounded, to first order, by e = ‖F(x) − x‖₂ / σ_min(I − J) (:func:`error_bounds`);
   two points of one map are one when they lie within ``merge`` × (e₁ + e₂), and never
   closer than MERGE_FLOOR apart.
4. **Classify** (:func:`classify`) by the eigenvalues of J: stable (all |λ| < 1),
   unstable (all > 1) or saddle.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch

from callosum.framework.store.atomic import atomic_path

if TYPE_CHECKING:
    from callosum.api import Rows

CLASSES = ("stable", "saddle", "unstable")
MERGE_FLOOR = 1e-9  # distinct fixed points of a smooth map are never closer than this here
JACOBIAN_ROWS = 50_000  # rows (points × state size) per backward pass of a Jacobian

Residual = Callable[[np.ndarray, np.ndarray], np.ndarray]
Jacobian = Callable[[np.ndarray, np.ndarray], np.ndarray]


class Settings(Protocol):
    """The search settings a probe config carries (its field names)."""

    @property
    def iterations(self) -> int: ...
    @property
    def lr(self) -> float: ...
    @property
    def tolerance(self) -> float: ...
    @property
    def newton(self) -> int: ...
    @property
    def residual(self) -> float: ...
    @property
    def merge(self) -> float: ...


@dataclass(frozen=True)
class Search:
    """The settings of :func:`find` when no probe config carries them."""

    iterations: int = 800
    lr: float = 0.02
    tolerance: float = 1e-5
    newton: int = 60
    residual: float = 1e-12
    merge: float = 10.0


@dataclass(frozen=True)
class Map:
    """A batch of maps: ``search`` (torch, whole batch), ``residual`` and ``jacobian``
    (float64 numpy, on rows of it); see the module docstring."""

    search: Callable[[torch.Tensor], torch.Tensor]
    residual: Residual
    jacobian: Jacobian


def adam_search(
    f: Callable[[torch.Tensor], torch.Tensor], x0: torch.Tensor, iterations: int, lr: float
) -> tuple[np.ndarray, np.ndarray]:
    """Adam on q(x) = ½‖f(x) − x‖² for every row at once, in x0's dtype; returns the end
    states and their q (float64)."""
    x = x0.clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=lr)
    for _ in range(iterations):
        opt.zero_grad()
        (0.5 * ((f(x) - x) ** 2).sum(-1)).sum().backward()
        opt.step()
    with torch.no_grad():
        return x.detach().double().numpy(), (0.5 * ((f(x) - x) ** 2).sum(-1)).double().numpy()


def newton_polish(
    residual: Residual, jacobian: Jacobian, x: np.ndarray, steps: int, tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """Damped Newton on F(x) − x = 0 for every row at once (float64); returns the
    polished rows and their residuals ‖F(x) − x‖∞. A step is halved (up to 8 times)
    until the residual falls, so a row never gets worse."""
    x = np.asarray(x, dtype=np.float64).copy()
    eye = np.eye(x.shape[-1])
    every = np.arange(len(x))
    r = residual(every, x)
    size = np.abs(r).max(1) if len(x) else np.zeros(0)
    damping = 0.5 ** np.arange(9)
    for _ in range(steps):
        active = size > tol
        if not active.any():
            break
        a = np.flatnonzero(active)
        jac = jacobian(a, x[a])
        try:
            delta = np.linalg.solve(jac - eye, -r[a][..., None])[..., 0]
        except np.linalg.LinAlgError:  # a singular row: least squares for all of them
            delta = np.stack([np.linalg.lstsq(j - eye, -ri, rcond=None)[0] for j, ri in zip(jac, r[a])])
        trial = x[a][None] + damping[:, None, None] * delta[None]  # (damping, rows, n)
        tsize = np.abs(residual(a, trial)).max(-1)
        better = tsize < size[a][None]
        pick = np.where(better.any(0), better.argmax(0), -1)
        moved = pick >= 0
        rows = a[moved]
        x[rows] = trial[pick[moved], np.flatnonzero(moved)]
        r[rows] = residual(rows, x[rows])
        size[rows] = np.abs(r[rows]).max(1)
        if not moved.any():
            break
    return x, size


def error_bounds(residual: Residual, jacobian: Jacobian, rows: np.ndarray, x: np.ndarray) -> np.ndarray:
    """First-order bound on each point's distance to the true fixed point:
    ‖F(x) − x‖₂ / σ_min(I − J)."""
    if not len(x):
        return np.zeros(0)
    r = residual(rows, x)
    smallest = np.linalg.svd(np.eye(x.shape[-1]) - jacobian(rows, x), compute_uv=False)[:, -1]
    return np.linalg.norm(r, axis=1) / np.maximum(smallest, 1e-300)


def merge(points: np.ndarray, bounds: np.ndarray, factor: float) -> np.ndarray:
    """Indices of one representative (the smallest error bound) of every group of
    points within ``factor`` × (e₁ + e₂) of each other (transitively)."""
    if not len(points):
        return np.zeros(0, dtype=int)
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    near = d <= np.maximum(factor * (bounds[:, None] + bounds[None]), MERGE_FLOOR)
    group = np.arange(len(points))
    for _ in range(len(points)):  # label propagation to the smallest index: connected components
        new = np.where(near, group[None], len(points)).min(1)
        if np.array_equal(new, group):
            break
        group = new
    order = np.lexsort((bounds, group))
    first = np.r_[True, group[order][1:] != group[order][:-1]]
    return np.sort(order[first])


def classify(jac: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Class index (CLASSES), spectral radius and eigenvalues (sorted by modulus,
    largest first) of each Jacobian (B, n, n)."""
    if not len(jac):
        return np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, jac.shape[-1]), dtype=complex)
    eig = np.linalg.eigvals(jac)
    size = np.abs(eig)
    cls = np.where(size.max(1) < 1, 0, np.where(size.min(1) > 1, 2, 1))
    order = np.argsort(-size, axis=1, kind="stable")
    return cls, size.max(1), np.take_along_axis(eig, order, 1)


def find(fmap: Map, starts: np.ndarray, groups: np.ndarray, cfg: Settings) -> list[dict[str, np.ndarray]]:
    """The fixed points of each map of the batch, found from its starts: ``starts`` (B, n)
    and ``groups`` (B,) the map (0 … G − 1) each start belongs to; per map the merged
    polished points ``x`` with ``class``, ``radius``, ``eigenvalues``, ``residual``
    (‖F(x) − x‖∞), ``q`` (½‖F(x) − x‖²) and ``error_bound``."""
    x0 = torch.as_tensor(starts)
    ends, q = adam_search(fmap.search, x0, cfg.iterations, cfg.lr)
    candidate = np.flatnonzero(q < cfg.tolerance)
    polished, size = np.zeros_like(ends), np.full(len(ends), np.inf)
    rows_residual = lambda a, x: fmap.residual(candidate[a], x)  # noqa: E731
    rows_jacobian = lambda a, x: fmap.jacobian(candidate[a], x)  # noqa: E731
    polished[candidate], size[candidate] = newton_polish(
        rows_residual, rows_jacobian, ends[candidate], cfg.newton, cfg.residual
    )
    out = []
    for g in range(int(groups.max()) + 1 if len(groups) else 0):
        rows = np.flatnonzero(groups == g)
        rows = rows[size[rows] < cfg.residual]
        bounds = error_bounds(fmap.residual, fmap.jacobian, rows, polished[rows])
        keep = rows[merge(polished[rows], bounds, cfg.merge)]
        pts = polished[keep]
        cls, radius, eig = classify(fmap.jacobian(keep, pts) if len(keep) else np.zeros((0, starts.shape[1])))
        r = fmap.residual(keep, pts) if len(keep) else np.zeros((0, starts.shape[1]))
        out.append(
            {
                "x": pts,
                "class": cls,
                "radius": radius,
                "eigenvalues": eig,
                "residual": size[keep],
                "q": 0.5 * (r**2).sum(-1),
                "error_bound": error_bounds(fmap.residual, fmap.jacobian, keep, pts),
                "start": keep,
            }
        )
    return out


def batched_jacobian(
    f: Callable[[np.ndarray, torch.Tensor], torch.Tensor], rows: np.ndarray, x: np.ndarray
) -> np.ndarray:
    """J[b] = ∂f/∂x at each row x[b] (B, n) → (B, n, n), float64: the rows repeated once
    per output and one backward pass with one-hot cotangents (in chunks of
    JACOBIAN_ROWS rows)."""
    b, n = x.shape
    out = np.zeros((b, n, n))
    chunk = max(1, JACOBIAN_ROWS // max(n, 1))
    eye = torch.eye(n, dtype=torch.float64)
    for lo in range(0, b, chunk):
        part = x[lo : lo + chunk]
        k = len(part)
        xt = torch.tensor(np.tile(part, (n, 1)), dtype=torch.float64, requires_grad=True)  # block j: output j
        y = f(np.tile(rows[lo : lo + chunk], n), xt)
        (grad,) = torch.autograd.grad(y, xt, eye.repeat_interleave(k, 0))
        out[lo : lo + k] = grad.reshape(n, k, n).transpose(0, 1).numpy()
    return out


def torch_map(
    f: Callable[[np.ndarray, torch.Tensor], torch.Tensor],
    index: np.ndarray,
    surrogate: Callable[[np.ndarray, torch.Tensor], torch.Tensor] | None = None,
) -> Map:
    """A :class:`Map` from one float64 torch function ``f(rows, x)``: x (len(rows), n) →
    F(x) for the maps ``rows`` (f's own numbering: a problem, an input); ``index`` (B,) is
    the map of each row of the batch searched. The search runs on f in float64 too, or on
    ``surrogate``, a map with the same fixed points that is easier to descend on."""
    index = np.asarray(index)
    descend = f if surrogate is None else surrogate

    def residual(rows: np.ndarray, x: np.ndarray) -> np.ndarray:
        flat = np.asarray(x, dtype=np.float64).reshape(-1, x.shape[-1])
        if not len(flat):
            return np.zeros(np.shape(x))
        with torch.no_grad():
            fx = f(np.tile(index[rows], len(flat) // len(rows)), torch.from_numpy(flat)).numpy()
        return (fx - flat).reshape(x.shape)

    return Map(
        search=lambda x: descend(index, x.double()),
        residual=residual,
        jacobian=lambda rows, x: batched_jacobian(f, index[rows], x),
    )


def save_points(path: Path, arrays: dict[str, Any]) -> Path:
    """Write a probe's points (``arrays``) to ``path``, a compressed ``.npz``, atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, allow_pickle=False, **arrays)
    return path


def point_rows(rows: Rows, points: dict[str, np.ndarray], condition: str, step: int) -> None:
    """The rows of one map's points: ``n_<class>`` per class, ``max_radius`` and
    ``max_residual`` (condition, step), and per point (condition ``condition:step``, step
    the point's index) its ``residual``, ``radius``, ``class`` and ``error_bound``."""
    cls = points["class"]
    for c, label in enumerate(CLASSES):
        rows.population(f"n_{label}", (cls == c).sum(), condition, step)
    if not len(cls):
        return
    rows.population("max_radius", points["radius"].max(), condition, step)
    rows.population("max_residual", points["residual"].max(), condition, step)
    index = np.arange(len(cls))
    for key in ("residual", "radius", "class", "error_bound"):
        rows.population(key, points[key], f"{condition}:{step}", index)

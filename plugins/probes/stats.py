"""Statistics the probes share, vectorised over units, locations and shuffles (numpy only).

Every fit is a linear regression solved once for a design shared by all units; permutation
tests shuffle the trial axis with one index array per shuffle, so a test of U units with
P shuffles is one (U, P, k) product rather than U·P fits.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def _r2(y: np.ndarray, design: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares coefficients (..., p) and R² (...) of y (..., k) on design (k, p)."""
    coef = y @ np.linalg.pinv(design).T
    resid = y - coef @ design.T
    total = ((y - y.mean(-1, keepdims=True)) ** 2).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        r2 = np.where(total > 1e-20, 1.0 - (resid**2).sum(-1) / total, 0.0)
    return coef, r2


CHUNK = 1 << 21  # elements of a shuffled block held at once (memory: a few × 16 MB)


def shuffled(stat: Callable[[np.ndarray], np.ndarray], y: np.ndarray, perms: np.ndarray) -> np.ndarray:
    """``stat`` (…, P, k) → (…, P) of y (…, k) with its trial axis shuffled by each of
    ``perms`` (P, k), over blocks of the leading axes so that memory stays bounded
    (the same numbers as ``stat(y[..., perms])``)."""
    lead, k = y.shape[:-1], y.shape[-1]
    flat = y.reshape(-1, k)
    rows = max(1, CHUNK // max(perms.size, 1))
    parts = [stat(flat[i : i + rows][:, perms]) for i in range(0, len(flat), rows)]
    out = np.concatenate(parts) if parts else np.empty((0, len(perms)))
    return out.reshape(*lead, len(perms))


def recorded(y: np.ndarray, sd: float, rng: np.random.Generator) -> np.ndarray:
    """y with independent Gaussian noise of sd ``sd`` on every element: a deterministic
    network's responses as a recording with trial-to-trial variability would give them."""
    return y + rng.normal(0.0, sd, size=np.shape(y)) if sd else np.asarray(y, dtype=float)


def permutations(rng: np.random.Generator, shuffles: int, k: int) -> np.ndarray:
    """(shuffles, k) independent permutations of k trials."""
    return np.argsort(rng.random((shuffles, k)), axis=1)


def perm_pvalue(observed: np.ndarray, null: np.ndarray) -> np.ndarray:
    """One-sided p of ``observed`` (...) against shuffled statistics (..., P), with the
    +1 correction so that p is never 0."""
    return (1 + (null >= observed[..., None] - 1e-12).sum(-1)) / (1 + null.shape[-1])


def _cosine_design(theta_deg: np.ndarray) -> np.ndarray:
    t = np.radians(theta_deg)
    return np.stack([np.ones_like(t), np.cos(t), np.sin(t)], -1)


def cosine_pd(theta_deg: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Preferred direction only (degrees), for bootstrap resamples."""
    coef, _ = _r2(y, _cosine_design(theta_deg))
    return np.degrees(np.arctan2(coef[..., 2], coef[..., 1])) % 360.0


def cosine_fit(
    theta_deg: np.ndarray, y: np.ndarray, rng: np.random.Generator, shuffles: int = 500
) -> dict[str, np.ndarray]:
    """Fit y = b0 + b·cos(θ − θpd) by regression on [1, cos θ, sin θ] over the last axis.

    Returns b0, b (≥ 0), pd (degrees in [0, 360)), r2 and p, the permutation p-value of
    R² with the directions shuffled across trials; and ``share``, the first harmonic's
    share of the direction-dependent variance: the fit's sum of squares over the
    between-direction sum of squares of the direction means (trials grouped by equal θ;
    in [0, 1], 1 for a pure cosine, NaN where the direction means do not differ).
    """
    design = _cosine_design(theta_deg)
    coef, r2 = _r2(y, design)
    perms = permutations(rng, shuffles, len(design))
    null = shuffled(lambda z: _r2(z, design)[1], y, perms)
    _, groups = np.unique(np.round(np.asarray(theta_deg, dtype=float) % 360.0, 9), return_inverse=True)
    n_groups = int(groups.max()) + 1 if len(groups) else 0
    grand = y.mean(-1, keepdims=True)
    model = (((coef @ design.T) - grand) ** 2).sum(-1)
    between = (((group_means(y, groups, n_groups) @ np.eye(n_groups)[groups].T) - grand) ** 2).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(between > 1e-20, np.minimum(model / between, 1.0), np.nan)
    return {
        "b0": coef[..., 0],
        "b": np.hypot(coef[..., 1], coef[..., 2]),
        "pd": np.degrees(np.arctan2(coef[..., 2], coef[..., 1])) % 360.0,
        "r2": r2,
        "p": perm_pvalue(r2, null),
        "share": share,
    }


def planar_fit(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> dict[str, np.ndarray]:
    """z (..., k) = a + b·x + c·y over points (k,): coefficients and R² (Kettner's gain field)."""
    design = np.stack([np.ones_like(x), x, y], -1)
    coef, r2 = _r2(z, design)
    return {"a": coef[..., 0], "b": coef[..., 1], "c": coef[..., 2], "r2": r2}


def linear_r2(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """R² (...) of z (..., k) = a + b·x over points x (k, d): how much of a field is linear
    in the d coordinates x (e.g. the joint angles beside the hand's planar field)."""
    return _r2(z, np.concatenate([np.ones((len(x), 1)), x], -1))[1]


def group_means(y: np.ndarray, groups: np.ndarray, n_groups: int) -> np.ndarray:
    """Means (..., g) of y (..., k) over trial groups (k,) ∈ [0, n_groups) (0 for an empty group)."""
    onehot = np.eye(n_groups)[groups]  # (k, g)
    return (y @ onehot) / np.maximum(onehot.sum(0), 1)


def anova_f(y: np.ndarray, groups: np.ndarray, n_groups: int) -> np.ndarray:
    """One-way F statistic of y (..., k) over trial groups (k,) ∈ [0, n_groups)."""
    onehot = np.eye(n_groups)[groups]  # (k, g)
    counts = onehot.sum(0)
    means = (y @ onehot) / np.maximum(counts, 1)
    grand = y.mean(-1, keepdims=True)
    between = (((means - grand) ** 2) * counts).sum(-1) / max(n_groups - 1, 1)
    within = ((y - means @ onehot.T) ** 2).sum(-1) / max(len(groups) - n_groups, 1)
    return between / np.maximum(within, 1e-12)


def anova_pvalue(
    y: np.ndarray, groups: np.ndarray, n_groups: int, rng: np.random.Generator, shuffles: int = 500
) -> tuple[np.ndarray, np.ndarray]:
    """F and its permutation p-value (responses shuffled across trials and groups)."""
    f = anova_f(y, groups, n_groups)
    null = shuffled(lambda z: anova_f(z, groups, n_groups), y, permutations(rng, shuffles, len(groups)))
    return f, perm_pvalue(f, null)


def rayleigh(angles_deg: np.ndarray) -> tuple[float, float, float]:
    """Rayleigh test of uniformity: (mean resultant length R, z = nR², p) with the usual
    small-sample correction of p (Zar, eq. 27.4)."""
    a = np.radians(np.asarray(angles_deg, dtype=float))
    a = a[np.isfinite(a)]
    n = len(a)
    if n < 2:
        return float("nan"), float("nan"), float("nan")
    r = float(np.hypot(np.cos(a).mean(), np.sin(a).mean()))
    z = n * r * r
    p = float(np.exp(np.sqrt(1 + 4 * n + 4 * (n * n - (n * r) ** 2)) - (1 + 2 * n)))
    return r, z, min(max(p, 0.0), 1.0)


def angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed difference a − b wrapped to (−180, 180] degrees."""
    return -((np.asarray(b) - np.asarray(a) + 180.0) % 360.0 - 180.0)


def circular_corr(a_deg: np.ndarray, b_deg: np.ndarray) -> float:
    """Fisher–Lee circular correlation of paired angles (NaN pairs dropped)."""
    ok = np.isfinite(a_deg) & np.isfinite(b_deg)
    if ok.sum() < 3:
        return float("nan")
    a, b = np.radians(a_deg[ok]), np.radians(b_deg[ok])
    ma = np.arctan2(np.sin(a).mean(), np.cos(a).mean())
    mb = np.arctan2(np.sin(b).mean(), np.cos(b).mean())
    sa, sb = np.sin(a - ma), np.sin(b - mb)
    den = np.sqrt((sa**2).sum() * (sb**2).sum())
    return float((sa * sb).sum() / den) if den > 0 else float("nan")


def mean_ci(samples: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and a normal-approximation 95 % interval of the mean over ``axis``."""
    mean = samples.mean(axis)
    n = samples.shape[axis]
    half = 1.96 * samples.std(axis, ddof=1) / np.sqrt(n) if n > 1 else np.zeros_like(mean)
    return mean, mean - half, mean + half

"""jPCA (Churchland et al. 2012, *Neural population dynamics during reaching*): how much
of a population's condition-averaged trajectories is explained by rotational dynamics.

:func:`jpca` takes condition-averaged trajectories ``X`` (condition × time × unit) and,
in this order (every choice is declared here, and the probe writes its parameters into
its rows):

1. **Soft normalisation** (``soft``; None: none): each unit is divided by its range over
   every condition and time step plus ``soft`` (Churchland et al.: range + 5 spikes/s),
   so that a few high-range units do not dominate while near-silent ones are not blown up.
2. **Mean-centring across conditions** (``centre``, default on): at every time step the
   mean over conditions is subtracted, removing the condition-independent part of the
   response (which jPCA does not try to explain). A linear system stays the same linear
   system after it: the mean trajectory obeys the same dynamics.
3. **PCA** to ``k`` dimensions (default 6; at most the number of units and the data's
   numerical rank — singular values above ``RANK_TOL`` times the largest — rounded down
   to an even number, since rotations come in planes; dimensions of no variance would
   only fit rounding noise): ``Z = X W`` on the time × condition samples, ``W`` the top
   right singular vectors of the prepared data (already centred in step 2 when
   ``centre``; not centred again otherwise).
4. **Derivative**: ``dZ = Z[t+1] − Z[t]`` (one time step is the unit of time) paired
   with the midpoint state ``(Z[t] + Z[t+1]) / 2`` (the trapezoidal rule). With the
   midpoint, a discrete rotation ``Z[t+1] = Z[t] R`` (R orthogonal) is fitted *exactly*
   by a skew-symmetric M (the Cayley transform 2 (R − I)(R + I)⁻¹), and the rotation's
   angle per step is recovered exactly from M's eigenvalue ±iω as θ = 2 arctan(ω / 2).
5. **Least squares** ``dZ ≈ Z M`` (rows are states) for an unconstrained M
   (``lstsq``), for M skew-symmetric (Mᵀ = −M) and for M symmetric (Mᵀ = M): each
   constrained fit is the proper least-squares solve over the constrained matrices (a
   linear basis of the k(k−1)/2 skew, or k(k+1)/2 symmetric, matrices, regressed on
   ``vec(dZ)``), not the skew or symmetric part of the unconstrained M.
6. **R²** of each fit: ``1 − Σ(dZ − Z M)² / Σ dZ²`` (the sums of squares about zero, as
   Churchland et al.'s code; with centring every column of dZ has mean zero anyway);
   ``ratio`` = R²_skew / R²_full (their headline: how much of the best linear fit a
   purely rotational one keeps); R²_sym is the best purely symmetric (expanding /
   decaying, non-rotational) fit for contrast.
7. **The top jPC plane**: the eigenvalue pair ±iω of M_skew with the largest |ω| (the
   fastest rotation); its eigenvector's real and imaginary parts span the plane, oriented
   so that the trajectories rotate counter-clockwise in it (jPC1 → jPC2) and
   orthonormalised; in unit space ``plane = W E`` (unit × 2, orthonormal). ``plane_variance``
   is the share of the prepared data's total variance (all units, not just the k PCs)
   that lies in that plane, ``pca_variance`` that of the k PCs; ``r2_plane`` is R² of
   the skew fit restricted to the plane (dZ projected onto it against the rotation
   there). ``frequency`` is θ / 2π in cycles per time step, ``period`` 2π / θ steps.

A rotation-free data set has M_skew = 0 (or no distinct pair): frequency 0, period inf.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class JPCAFit:
    """What :func:`jpca` finds (see the module docstring for each quantity)."""

    k: int
    r2_full: float
    r2_skew: float
    r2_sym: float
    ratio: float
    r2_plane: float
    frequency: float  # cycles per time step of the top plane's rotation
    period: float  # time steps per cycle
    plane_variance: float
    pca_variance: float
    plane: np.ndarray  # (unit, 2) orthonormal basis of the top jPC plane in (normalised) unit space
    projection: np.ndarray  # (condition, time, 2) the prepared data in that plane
    frequencies: np.ndarray  # (k // 2,) every plane's frequency, fastest first
    m_full: np.ndarray
    m_skew: np.ndarray
    m_sym: np.ndarray


def prepare(x: np.ndarray, soft: float | None = None, centre: bool = True) -> np.ndarray:
    """Steps 1–2: soft-normalised (by range + ``soft``) and mean-centred across conditions
    (condition × time × unit in, same shape out)."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 3:
        raise ValueError(f"jPCA needs condition × time × unit trajectories, not shape {x.shape}")
    if soft is not None:
        span = x.max(axis=(0, 1)) - x.min(axis=(0, 1))
        x = x / (span + soft)
    if centre:
        x = x - x.mean(axis=0, keepdims=True)
    return x


RANK_TOL = 1e-5
"""Singular values below this share of the largest count as zero (float32 recordings
round at about 1e-7 of their values)."""


def pca(x: np.ndarray, k: int) -> np.ndarray:
    """Step 3: the top principal directions (unit × k') of samples × unit ``x``: k' = ``k``
    at most, no more than its numerical rank, rounded down to even."""
    _, s, vt = np.linalg.svd(x, full_matrices=False)
    rank = int((s > RANK_TOL * s[0]).sum()) if len(s) and s[0] > 0 else 0
    return vt[: min(k, rank) // 2 * 2].T


def derivative(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 4: (midpoint states, one-step differences), each (condition·(time−1), k)."""
    mid = 0.5 * (z[:, 1:] + z[:, :-1])
    diff = z[:, 1:] - z[:, :-1]
    return mid.reshape(-1, z.shape[-1]), diff.reshape(-1, z.shape[-1])


def basis(k: int, kind: str) -> np.ndarray:
    """A basis (p, k, k) of the skew-symmetric (``kind`` = "skew") or symmetric ("sym")
    k × k matrices."""
    out = []
    for i in range(k):
        for j in range(i, k):
            if i == j and kind == "skew":
                continue
            b = np.zeros((k, k))
            b[i, j] = 1.0
            b[j, i] += -1.0 if kind == "skew" else (1.0 if i != j else 0.0)
            out.append(b)
    return np.array(out)


def constrained_fit(z: np.ndarray, dz: np.ndarray, kind: str) -> np.ndarray:
    """Step 5: the least-squares M of ``dz ≈ z M`` among the skew ("skew") or symmetric
    ("sym") matrices: ``vec(z B_p)`` regressed on ``vec(dz)`` over the basis ``B``."""
    k = z.shape[1]
    b = basis(k, kind)
    design = np.einsum("ni,pij->njp", z, b).reshape(-1, len(b))  # column p: vec(z @ B_p)
    h, *_ = np.linalg.lstsq(design, dz.reshape(-1), rcond=None)
    return np.einsum("p,pij->ij", h, b)


def r_squared(z: np.ndarray, dz: np.ndarray, m: np.ndarray) -> float:
    """Step 6: 1 − Σ(dz − z m)² / Σ dz² (NaN when dz is all zero)."""
    total = float((dz**2).sum())
    return float(1.0 - ((dz - z @ m) ** 2).sum() / total) if total > 0 else float("nan")


def planes(m_skew: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 7: the rotation planes of a skew-symmetric M, fastest first: their
    continuous-time rates ω ≥ 0 (k // 2,) and bases (k // 2, k, 2), each oriented so
    that ``dz = z M`` turns counter-clockwise from its first column to its second."""
    k = m_skew.shape[0]
    # dz = z M in rows is dzᵀ = Mᵀ zᵀ = −M zᵀ in columns: the eigenvectors of A = −M
    w, v = np.linalg.eig(-m_skew)
    order = np.argsort(-w.imag)  # +iω first, fastest first
    rates, bases = [], []
    for i in order[: k // 2]:
        a, b = v[:, i].real, v[:, i].imag
        # A a = −ω b and A b = ω a: in the basis (a, −b) the state turns counter-clockwise
        e, _ = np.linalg.qr(np.stack([a, -b], -1))
        e *= np.sign(np.diag(e.T @ np.stack([a, -b], -1)))[None]  # keep each column's direction
        rates.append(max(float(w[i].imag), 0.0))
        bases.append(e)
    return np.array(rates), np.array(bases)


def angle_per_step(rate: np.ndarray | float) -> np.ndarray:
    """The discrete rotation angle per step (radians) of a midpoint-fitted rate ω:
    θ = 2 arctan(ω / 2) (the inverse Cayley map; exact for a discrete rotation)."""
    return 2.0 * np.arctan(np.asarray(rate, dtype=float) / 2.0)


def jpca(x: np.ndarray, k: int = 6, soft: float | None = None, centre: bool = True) -> JPCAFit:
    """jPCA of condition-averaged trajectories ``x`` (condition × time × unit); see the
    module docstring. ValueError when there are fewer than 2 units, 2 time steps or (with
    ``centre``) 2 conditions."""
    x = prepare(x, soft, centre)
    c, t, n = x.shape
    if t < 2 or n < 2 or (centre and c < 2):
        raise ValueError(f"jPCA needs at least 2 time steps, 2 units and 2 conditions (got {c} × {t} × {n})")
    flat = x.reshape(-1, n)
    w = pca(flat, k)
    k = w.shape[1]
    if k < 2:
        raise ValueError("jPCA needs at least 2 dimensions of variance (k ≥ 2)")
    z = (flat @ w).reshape(c, t, k)
    mid, diff = derivative(z)
    m_full, *_ = np.linalg.lstsq(mid, diff, rcond=None)
    m_skew = constrained_fit(mid, diff, "skew")
    m_sym = constrained_fit(mid, diff, "sym")
    r2_full, r2_skew, r2_sym = (r_squared(mid, diff, m) for m in (m_full, m_skew, m_sym))
    rates, bases = planes(m_skew)
    e = bases[0]
    plane = w @ e
    total = float((flat**2).sum())
    theta = angle_per_step(rates)
    with np.errstate(divide="ignore"):
        period = float(2 * np.pi / theta[0]) if theta[0] > 0 else float("inf")
    return JPCAFit(
        k=k,
        r2_full=r2_full,
        r2_skew=r2_skew,
        r2_sym=r2_sym,
        ratio=r2_skew / r2_full if r2_full else float("nan"),
        r2_plane=r_squared(mid @ e, diff @ e, e.T @ m_skew @ e),
        frequency=float(theta[0] / (2 * np.pi)),
        period=period,
        plane_variance=float(((flat @ plane) ** 2).sum() / total) if total > 0 else float("nan"),
        pca_variance=float(((flat @ w) ** 2).sum() / total) if total > 0 else float("nan"),
        plane=plane,
        projection=(flat @ plane).reshape(c, t, 2),
        frequencies=theta / (2 * np.pi),
        m_full=m_full,
        m_skew=m_skew,
        m_sym=m_sym,
    )

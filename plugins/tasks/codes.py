"""Input codes shared by the tasks: linear joint angles and Gaussian place codes."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from callosum.framework.contracts import Body


def linear_code(q: np.ndarray, body: Body) -> np.ndarray:
    """One unit per joint angle, (q − mid-range) / half-range: −1 … 1 over the limits."""
    lo, hi = body.joint_limits
    return (np.asarray(q, dtype=float) - (lo + hi) / 2) / ((hi - lo) / 2)


def place_code_1d(x: np.ndarray, centres: np.ndarray, width: float) -> np.ndarray:
    """Gaussian tuning curves exp(−(x − c)² / 2w²); NaN input (no target) gives zeros."""
    x = np.asarray(x, dtype=float)[..., None]
    code = np.exp(-((x - centres) ** 2) / (2 * width**2))
    return np.where(np.isnan(x), 0.0, code)


def place_code_2d(xy: np.ndarray, grid_x: np.ndarray, grid_y: np.ndarray, width: float) -> np.ndarray:
    """A units-by-units grid of 2-D Gaussians, flattened row-major (y outer, x inner)."""
    gx = place_code_1d(xy[..., 0], grid_x, width)
    gy = place_code_1d(xy[..., 1], grid_y, width)
    return (gy[..., :, None] * gx[..., None, :]).reshape(*gx.shape[:-1], -1)


def broadcast_rows(values: np.ndarray, like: np.ndarray) -> np.ndarray:
    """Per-problem values (n, ...) broadcast over the step axes of postures (n, [T,] 4)."""
    values = np.asarray(values)
    extra = like.ndim - 2
    return values.reshape(values.shape[:1] + (1,) * extra + values.shape[1:])


def posture_and_code(q: np.ndarray, code: np.ndarray, body: Body) -> np.ndarray:
    """Network input: the linear code of q (n, [T,] 4) then the per-problem target code
    (n, units), repeated over the step axis."""
    code = broadcast_rows(code, q)
    code = np.broadcast_to(code, q.shape[:-1] + code.shape[-1:])
    return np.concatenate([linear_code(q, body), code], axis=-1)

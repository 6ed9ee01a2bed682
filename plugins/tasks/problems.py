"""Validation of problems files: named arrays with the right shapes, finite where required."""

from __future__ import annotations

from typing import Mapping

import numpy as np


def require_arrays(
    arrays: Mapping[str, np.ndarray], shapes: Mapping[str, tuple[int, ...]], *, allow_nan: tuple[str, ...] = ()
) -> dict[str, np.ndarray]:
    """Check that each named array exists with shape (n, *shape) for one common n."""
    missing = [k for k in shapes if k not in arrays]
    if missing:
        raise ValueError(f"problems file lacks array(s) {missing}; needs {list(shapes)}")
    out = {k: np.asarray(arrays[k]) for k in shapes}
    for key, tail in shapes.items():
        if out[key].ndim == 0:
            raise ValueError(f"array {key!r} is a single value (0-d); it must have shape {('n', *tail)}")
    n = len(out[next(iter(shapes))])
    for key, tail in shapes.items():
        if out[key].shape != (n, *tail):
            raise ValueError(f"array {key!r} must have shape {('n', *tail)} with n = {n}; got {out[key].shape}")
        if out[key].dtype != bool:
            out[key] = out[key].astype(float)
            if key not in allow_nan and not np.isfinite(out[key]).all():
                raise ValueError(f"array {key!r} must be finite")
    return out

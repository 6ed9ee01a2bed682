"""What every contract check of :mod:`callosum.framework.testing` shares: the error it
raises, the checker that names the component in every message, and the small inputs
the checks build and draw.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from callosum.framework.components import Kind
from callosum.framework.contracts import Array, Body
from callosum.framework.plugins import registry


class ContractError(AssertionError):
    """A component breaks its contract; the message says which member and how."""


class Checker:
    """Assertions and guarded calls that prefix every message with the component."""

    def __init__(self, kind: Kind, name: str) -> None:
        self.what = f"{kind} {name!r}"

    def expect(self, ok: Any, message: str) -> None:
        if not bool(ok):
            raise ContractError(f"{self.what}: {message}")

    def call(self, label: str, fn: Callable[..., Any], *args: Any, **kw: Any) -> Any:
        """``fn(*args)``; an exception becomes a ContractError naming the call."""
        try:
            return fn(*args, **kw)
        except ContractError:
            raise
        except Exception as exc:
            raise ContractError(f"{self.what}: {label} raised {type(exc).__name__}: {exc}") from exc

    def shape(self, label: str, value: Any, shape: tuple[int, ...]) -> Array:
        array = np.asarray(value)
        self.expect(array.shape == shape, f"{label} must have shape {shape}, got {array.shape}")
        return array


def built(kind: Kind, name: str, *context: Any) -> Any:
    """The registered component ``name`` of ``kind``, built from its default config (a
    task for the body in ``context``)."""
    return registry().get(kind, name).build(None, *context)


def safe_postures(check: Checker, body: Body, k: int, rng: np.random.Generator) -> tuple[Array, Array]:
    """``k`` safe postures from uniform draws within the limits, and all the draws' codes."""
    lo, hi = body.joint_limits
    q = rng.uniform(lo, hi, size=(512, body.n_joints))
    codes = check.shape("classify(q (512, n_joints))", check.call("classify(q)", body.classify, q), (512,))
    check.expect(set(np.unique(codes)) <= {0, 1, 2, 3}, f"classify codes must be 0–3, got {np.unique(codes)}")
    safe = q[codes == 0]
    check.expect(len(safe) >= k, f"only {len(safe)} of 512 uniform postures classify as safe (0)")
    return safe[:k], codes

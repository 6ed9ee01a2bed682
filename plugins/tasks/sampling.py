"""Samplers shared by the tasks: random-but-hard postures (DESIGN §5) and movement chains."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pydantic import Field

from callosum.api import ComponentConfig

if TYPE_CHECKING:
    from callosum.api import Body


class HardSamplerConfig(ComponentConfig):
    mean: tuple[float, ...] = Field(
        (100.0, 80.0),
        min_length=1,
        description="per-joint mean, degrees: one value per joint, or fewer repeated over the joints in "
        "order (the default is every arm's (shoulder, elbow) of DESIGN §5)",
    )
    sd: float = Field(20.0, gt=0, description="per-joint standard deviation, degrees")

    def means(self, n_joints: int) -> np.ndarray:
        """The mean of each of ``n_joints`` joints (``mean`` repeated over them)."""
        return np.resize(np.asarray(self.mean, dtype=float), n_joints)


class ContinuousConfig(ComponentConfig):
    """Continuous movement (§4.2): each goal is the next movement's start."""

    enabled: bool = False
    hold_max: int = Field(10, ge=0, le=100, description="hold 0…hold_max steps at each goal")


def sample_safe_postures(body: Body, n: int, rng: np.random.Generator, cfg: HardSamplerConfig) -> np.ndarray:
    """n postures ~ N(mean, sd²) per joint, keeping only in-range *safe* ones.

    Rejection runs in vectorised batches; the draw order depends only on ``rng``, so a
    seed fixes the sample.
    """
    out: list[np.ndarray] = []
    have = 0
    while have < n:
        q = rng.normal(cfg.means(body.n_joints), cfg.sd, size=(max(2 * (n - have), 64), body.n_joints))
        q = q[body.classify(q) == 0]
        out.append(q)
        have += len(q)
    return np.concatenate(out)[:n]


def chain_starts(first: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Starts of a movement chain: the first start, then each previous goal."""
    return np.concatenate([first[None], goals[:-1]])


def holds(n: int, rng: np.random.Generator, cfg: ContinuousConfig) -> np.ndarray:
    """Steps to hold still after each movement (zeros unless continuous)."""
    if not cfg.enabled:
        return np.zeros(n, dtype=np.int64)
    return rng.integers(0, cfg.hold_max + 1, size=n)

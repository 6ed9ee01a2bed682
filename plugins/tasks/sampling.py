"""The random-but-hard posture sampler (DESIGN §5), shared by every task that needs starts."""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field

from framework.components import ComponentConfig


class HardSamplerConfig(ComponentConfig):
    mean: tuple[float, float, float, float] = (100.0, 80.0, 100.0, 80.0)
    sd: float = Field(20.0, gt=0, description="per-joint standard deviation, degrees")


def sample_safe_postures(body: Any, n: int, rng: np.random.Generator, cfg: HardSamplerConfig) -> np.ndarray:
    """n postures ~ N(mean, sd²) per joint, keeping only in-range *safe* ones.

    Rejection runs in vectorised batches; the draw order depends only on ``rng``, so a
    seed fixes the sample.
    """
    out: list[np.ndarray] = []
    have = 0
    while have < n:
        q = rng.normal(cfg.mean, cfg.sd, size=(max(2 * (n - have), 64), 4))
        q = q[body.classify(q) == 0]
        out.append(q)
        have += len(q)
    return np.concatenate(out)[:n]

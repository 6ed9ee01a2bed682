"""Shared fixtures: the default body and task, and a per-session map cache."""

from __future__ import annotations

import numpy as np
import pytest

from plugins.tasks.posture_to_posture import PostureToPosture, PostureToPostureConfig
from plugins.two_arm_planar.body import TwoArmPlanar, TwoArmPlanarConfig


@pytest.fixture(scope="session", autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Keep caches out of the working tree; one map build serves the whole session."""
    mp = pytest.MonkeyPatch()
    mp.setenv("CALLOSUM_CACHE", str(tmp_path_factory.mktemp("cache")))
    yield
    mp.undo()


@pytest.fixture(scope="session")
def body() -> TwoArmPlanar:
    return TwoArmPlanar(TwoArmPlanarConfig())


@pytest.fixture(scope="session")
def task() -> PostureToPosture:
    return PostureToPosture(PostureToPostureConfig())


@pytest.fixture(scope="session")
def hard_problems(body, task) -> dict[str, np.ndarray]:
    return task.sample(body, 300, np.random.default_rng(123))

"""Independent random streams per purpose, so a seed never reuses another stream's draws.

A run's evaluation problems and a teacher dataset with the same integer seed must not
be the same problems (networks would be scored on their training tasks): each purpose
spawns its own stream from (seed, purpose tag).
"""

from __future__ import annotations

import numpy as np

_EVALUATION, _DATASET, _TRAINING, _TUNING = 0xE7A1, 0xDA7A, 0x7A11, 0x7E57

STREAMS = {"test": _EVALUATION, "tune": _TUNING}


def evaluation_rng(seed: int, stream: str = "test") -> np.random.Generator:
    """Problems a run is scored on: the ``test`` stream for reported results, the ``tune``
    stream for choosing training recipes (a separate stream, so a recipe is never chosen
    on the problems it is then reported on)."""
    return np.random.default_rng([seed, STREAMS[stream]])


def dataset_rng(seed: int) -> np.random.Generator:
    """Problems a teacher dataset is planned from."""
    return np.random.default_rng([seed, _DATASET])


def training_seed(seed: int) -> int:
    """Seed for network initialisation, batching and validation split."""
    return int(np.random.default_rng([seed, _TRAINING]).integers(2**31))

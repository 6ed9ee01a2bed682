"""Independent random streams per purpose, so a seed never reuses another stream's draws.

A run's evaluation problems and a teacher dataset with the same integer seed must not
be the same problems (networks would be scored on their training tasks): each purpose
spawns its own stream from (seed, purpose tag).
"""

from __future__ import annotations

import numpy as np

_EVALUATION, _DATASET, _TRAINING = 0xE7A1, 0xDA7A, 0x7A11


def evaluation_rng(seed: int) -> np.random.Generator:
    """Problems a run is scored on."""
    return np.random.default_rng([seed, _EVALUATION])


def dataset_rng(seed: int) -> np.random.Generator:
    """Problems a teacher dataset is planned from."""
    return np.random.default_rng([seed, _DATASET])


def training_seed(seed: int) -> int:
    """Seed for network initialisation, batching and validation split."""
    return int(np.random.default_rng([seed, _TRAINING]).integers(2**31))

"""Batches of joint-space trajectories, the currency between planners, networks and scoring."""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np


@dataclass
class Trajectories:
    """NaN-padded postures (n, T, n_joints); ``lengths[i]`` valid postures, the first is the start.

    ``targets`` (same shape, optional) holds the planner's intermediate point p at each
    posture, so teacher pairs are (q, p − q). ``budget`` is the step allowance, one for
    all or one per trajectory (n,): a trajectory that used all of it without an outcome
    is *oscillating*, one that ended earlier is *stopped*.
    """

    postures: np.ndarray
    lengths: np.ndarray
    budget: int | np.ndarray
    targets: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.lengths)

    @property
    def steps(self) -> np.ndarray:
        return self.lengths - 1

    def final(self) -> np.ndarray:
        """Last valid posture of each trajectory (n, n_joints)."""
        return self.postures[np.arange(len(self)), self.lengths - 1]

    def subset(self, rows: np.ndarray) -> "Trajectories":
        """The trajectories selected by ``rows`` (a mask or indices)."""
        targets = None if self.targets is None else self.targets[rows]
        budget = cast(np.ndarray, self.budget)[rows] if np.ndim(self.budget) else self.budget  # np.ndim does not narrow
        return Trajectories(self.postures[rows], self.lengths[rows], budget, targets)

    @staticmethod
    def concatenate(parts: list["Trajectories"]) -> "Trajectories":
        width = max(p.postures.shape[1] for p in parts)

        def pad(a: np.ndarray) -> np.ndarray:
            out = np.full((a.shape[0], width, a.shape[2]), np.nan)
            out[:, : a.shape[1]] = a
            return out

        targets = (
            None
            if any(p.targets is None for p in parts)
            else np.concatenate([pad(cast(np.ndarray, p.targets)) for p in parts])
        )
        return Trajectories(
            postures=np.concatenate([pad(p.postures) for p in parts]),
            lengths=np.concatenate([p.lengths for p in parts]),
            budget=np.concatenate([np.broadcast_to(p.budget, p.lengths.shape) for p in parts]),
            targets=targets,
        )

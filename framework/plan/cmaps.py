"""Configuration-space maps (DESIGN §2): every grid cell labelled by its centre posture."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from callosum.framework.progress import stage
from callosum.framework.store.cache import cache_dir as default_cache_dir
from callosum.framework.store.cache import cached_array
from callosum.framework.provenance import code_of

if TYPE_CHECKING:
    from callosum.framework.contracts import Body

MAP_FORMAT = 1  # bump when the meaning of stored labels changes


@dataclass(frozen=True)
class ConfigSpaceMap:
    """Labels (r,) * n_joints uint8 with the body's codes: 0 safe, 1 near, 2 colliding."""

    labels: np.ndarray
    lo: float
    hi: float

    @property
    def resolution(self) -> int:
        return self.labels.shape[0]

    @property
    def width(self) -> float:
        return (self.hi - self.lo) / self.resolution

    @property
    def free(self) -> np.ndarray:
        """Cells a planner may use: only *safe* ones (near cells are the buffer)."""
        return self.labels == 0

    def cell_of(self, q: np.ndarray) -> np.ndarray:
        """Integer cell indices (..., n_joints) of postures, clipped to the grid."""
        idx = np.floor((np.asarray(q, dtype=float) - self.lo) / self.width).astype(np.int64)
        return np.clip(idx, 0, self.resolution - 1)

    def centre(self, idx: np.ndarray) -> np.ndarray:
        return self.lo + self.width * (np.asarray(idx, dtype=float) + 0.5)


def config_space_map(body: Body, resolution: int = 32, cache_dir: Path | None = None) -> ConfigSpaceMap:
    """The body's map at ``resolution`` cells per joint, from the verified cache or built
    (a stage line says so: the map is built once per machine, in the user's cache)."""
    if resolution < 2:
        raise ValueError(f"resolution must be at least 2 (got {resolution})")
    meta = {"body": body.params_hash(), "code": code_of(body), "resolution": resolution, "format": MAP_FORMAT}

    def build() -> np.ndarray:
        cells, where = f"{resolution}^{body.n_joints} cells", cache_dir or default_cache_dir()
        with stage(f"building the configuration-space map ({cells}; once, then cached in {where})"):
            return body.grid_labels(resolution)

    labels = cached_array("cmap", meta, build, directory=cache_dir)
    lo, hi = body.joint_limits
    return ConfigSpaceMap(labels=labels, lo=lo, hi=hi)

"""Self-touch planning data of the two-arm planar body, built once per body and
resolution and cached on disk."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from callosum.framework.plan.cmaps import ConfigSpaceMap, config_space_map
from callosum.framework.store.cache import cached_array
from callosum.plugins.two_arm_planar.planners.nf1_kernels.grid import links_of
from callosum.plugins.two_arm_planar.planners.nf1_kernels.touch import touch_fields
from callosum.plugins.two_arm_planar.touch import N_SIDES, PER_SIDE, sensor_mask

if TYPE_CHECKING:
    from callosum.framework.contracts import Body

FORMAT = 1


@dataclass(frozen=True)
class TouchData:
    """Per cell, the sensors its centre touches; per sensor, one NF1 field.

    Fields are stored only at *plannable* cells (free, or touching some sensor): at 32
    cells per joint and 56 sensors, 56 uint8 fields over ~0.55 M cells instead of 56 full
    1 M-cell maps.
    """

    cmap: ConfigSpaceMap
    bits: np.ndarray  # (cells, words) uint64, bit k % 64 of word k // 64 = touches sensor k
    index: np.ndarray  # (cells,) int32: cell → column of fields, −1 if not plannable
    fields: np.ndarray  # (n_sensors, n_plannable) uint8, 255 = unreachable

    @property
    def nbytes(self) -> int:
        """Memory of everything the self-touch planner keeps (bits, index, fields)."""
        return self.bits.nbytes + self.index.nbytes + self.fields.nbytes

    @property
    def n_sensors(self) -> int:
        return int(self.fields.shape[0])

    def sensor_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """Touching cells of every sensor, concatenated, with offsets (n_sensors + 1,)."""
        lists = [np.flatnonzero(sensor_mask(self.bits, k)) for k in range(self.n_sensors)]
        offsets = np.concatenate([[0], np.cumsum([len(c) for c in lists])])
        return np.concatenate(lists).astype(np.int64), offsets.astype(np.int64)


def sensors_per_side(body: Body) -> int:
    """The body's sensors per side (``sensors_per_side``; DESIGN's 8 for a body without it)."""
    return int(getattr(body, "sensors_per_side", PER_SIDE))


EMPTY_FIELDS = np.zeros((0, 0), dtype=np.uint8)
EMPTY_INDEX = np.zeros(0, dtype=np.int32)


def touch_data(body: Body, resolution: int) -> TouchData:
    """The body's touch data at ``resolution``, from the verified cache or built.

    The sensor count is the body's (``sensors_per_side``, in ``params_hash`` when not
    the default); a mask cached as one word per cell (cells,) reads as (cells, 1).
    """
    cmap = config_space_map(body, resolution)
    meta = {"body": body.params_hash(), "resolution": resolution, "format": FORMAT}
    bits = cached_array("touchcells", meta, lambda: body.touch_bits(cmap.labels)).reshape(cmap.labels.size, -1)
    n_sensors = N_SIDES * sensors_per_side(body)
    free = np.ascontiguousarray(cmap.free.ravel().astype(np.uint8))
    plannable = (free == 1) | (bits != 0).any(axis=1)
    index = np.where(plannable, np.cumsum(plannable) - 1, -1).astype(np.int32)

    def build() -> np.ndarray:
        fields, overflow = touch_fields(
            links_of(free, resolution), bits, index, int(plannable.sum()), resolution, n_sensors
        )
        if overflow.any():
            raise ValueError(f"NF1 values above 254 for sensors {np.flatnonzero(overflow).tolist()}")
        return fields

    return TouchData(cmap, bits, index, cached_array("touchfields", meta, build))

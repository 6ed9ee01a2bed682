"""Planner ``nf1``: the dissertation's NF1 wavefront planner with line-of-sight smoothing."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numba
import numpy as np
from pydantic import Field

from framework import hookimpl
from framework.cache import cached_array
from framework.cmaps import config_space_map
from framework.components import Component, ComponentConfig
from framework.trajectories import Trajectories
from plugins.planners import nf1_kernels as K
from plugins.two_arm_planar.kernels import PAIRS


class NF1Config(ComponentConfig):
    eta: float = Field(1.0, gt=0, description="step length, degrees (Euclidean in joint space)")
    resolution: int = Field(32, ge=4, le=64, description="map cells per joint")
    max_steps: int = Field(2000, gt=0, description="step budget per trajectory")
    chunk: int = Field(256, gt=0, description="tasks per parallel batch (bounds memory)")
    touch_offset: float = Field(0.25, ge=0, lt=1, description="self-touch aim off the surface, × sensor radius")


@dataclass(frozen=True)
class TouchFields:
    """All self-touch planning data: per-sensor NF1 fields stored at plannable cells only."""

    fields: np.ndarray  # (56, n_plannable) uint8, 255 = unreachable
    index: np.ndarray   # (cells,) int32: cell → column of fields, −1 if not plannable

    @property
    def nbytes(self) -> int:
        return self.fields.nbytes + self.index.nbytes


NO_TOUCH = TouchFields(np.zeros((0, 0), dtype=np.uint8), np.zeros(0, dtype=np.int32))


def touch_fields(body: Any, resolution: int) -> TouchFields:
    """Build (or load from the verified cache) one NF1 field per touch sensor."""
    cmap = config_space_map(body, resolution)
    meta = {"body": body.params_hash(), "resolution": resolution, "format": 1}
    bits = cached_array("touchcells", meta, lambda: body.touch_bits(cmap.labels))
    free = np.ascontiguousarray(cmap.free.ravel().astype(np.uint8))
    plannable = (free == 1) | (bits != 0)
    index = np.where(plannable, np.cumsum(plannable) - 1, -1).astype(np.int32)

    def build() -> np.ndarray:
        fields, overflow = K.touch_fields(free, bits, index, int(plannable.sum()), resolution)
        if overflow.any():
            raise ValueError(f"NF1 values above 254 for sensors {np.flatnonzero(overflow).tolist()}")
        return fields

    return TouchFields(cached_array("touchfields", meta, build), index)


class NF1Planner:
    """Plans each task on the body's configuration-space map (safe cells only).

    Posture goals: the wavefront seeds are the free cells around the goal that see the
    goal in a straight line, and it stops at the first free cell that sees the start.
    Touch targets (``target_pos``, an arc position): descent in the pre-computed field of
    the nearest sensor, then the final adjustment toward the exact target. The cell path
    is smoothed by always heading for the furthest visible path point. Visibility is
    checked on the grid and with the exact geometry, so every trajectory is
    collision-free under the continuous check, not only on the grid.
    """

    def __init__(self, config: NF1Config) -> None:
        self.config = config

    def plan(
        self,
        body: Any,
        task: Any,
        problems: Mapping[str, np.ndarray],
        progress: Callable[[int], None] | None = None,
    ) -> Trajectories:
        cfg = self.config
        cmap = config_space_map(body, cfg.resolution)
        free = np.ascontiguousarray(cmap.free.ravel().astype(np.uint8))
        starts = np.ascontiguousarray(problems["start"], dtype=float)
        goals = np.ascontiguousarray(task.goal_postures(problems), dtype=float)
        arcs = np.ascontiguousarray(problems.get("target_pos", np.full(len(starts), np.nan)), dtype=float)
        touch = touch_fields(body, cfg.resolution) if np.isfinite(arcs).any() else NO_TOUCH
        radius = body.config.sensor_radius
        parts = []
        for lo in range(0, len(starts), cfg.chunk):
            hi = min(lo + cfg.chunk, len(starts))
            q, p, lengths, _status = K.plan_batch(
                starts[lo:hi], goals[lo:hi], arcs[lo:hi], free, touch.fields, touch.index,
                cmap.lo, cmap.width, cmap.resolution, cfg.eta, body.check_step, body.length, PAIRS,
                radius, cfg.touch_offset * radius, cfg.max_steps, numba.get_num_threads(),
            )
            width = int(lengths.max())
            parts.append(Trajectories(q[:, :width], lengths, cfg.max_steps, p[:, :width]))
            if progress:
                progress(hi - lo)
        return Trajectories.concatenate(parts)


@hookimpl
def callosum_planners() -> list[Component]:
    return [
        Component(
            name="nf1",
            factory=NF1Planner,
            config=NF1Config,
            summary="NF1 wavefront + fixed-order descent + line-of-sight smoothing (DESIGN §4).",
        )
    ]

"""Planner ``nf1-clear``: nf1-one-arm with room to spare between the arms.

nf1's line-of-sight smoothing pulls a path as tight as the safe cells allow, so where
the arms pass each other the teacher's forearms come within the thickness band (a
clearance of 1/6 segment or less). A network that copies such a path a few degrees off
touches: the dual-task nets' first contacts are all forearm against forearm, part way
along the path (``callosum report contacts``). This planner first plans every posture-goal
task on the map of a body as thick as ``margin`` (a cell is free only if its centre
keeps that clearance), so the path's cells keep that much room. Where that plan does
not reach its goal under the strict reading (certified clear of contact, the idle hand
held at every step), and for every touch task, which must end at a surface, the plan
is nf1-one-arm's own. Strict, because where the thick map has no slice for the moving
arm alone, nf1-one-arm's 4-D fallback would move the idle arm out of the way and back
where the plain map holds it still. The step budget of a run comes from its planner,
so it grows with the detours (docs/decisions.md, "Clearance planner").
"""

from __future__ import annotations

from typing import Any, Callable, TYPE_CHECKING, cast

import numpy as np
from pydantic import Field

from callosum.api import Component, Trajectories, as_problems, hookimpl
from callosum.framework.drive.scoring import score
from callosum.plugins.two_arm_planar.planners.nf1 import NF1Config
from callosum.plugins.two_arm_planar.planners.nf1_one_arm import NF1OneArmPlanner
from callosum.plugins.two_arm_planar.body import require_two_arm

if TYPE_CHECKING:
    from callosum.api import Body, Problems, Task


class NF1ClearConfig(NF1Config):
    margin: float = Field(
        0.3,
        gt=0,
        description="clearance, in segment lengths, every cell centre of the first plan keeps "
        "(the body's thickness, 1/6, is nf1's own)",
    )


class NF1ClearPlanner(NF1OneArmPlanner):
    """:class:`NF1OneArmPlanner` on a map thickened to ``margin`` where that map reaches
    the goal, the plain map elsewhere (config as ``nf1`` plus ``margin``)."""

    config: NF1ClearConfig

    def plan(
        self,
        body: Body,
        task: Task,
        problems: Problems,
        progress: Callable[[int], None] | None = None,
    ) -> Trajectories:
        require_two_arm(body, "planner nf1-clear")
        n = len(problems["start"])
        arcs = np.asarray(problems.get("target_pos", np.full(n, np.nan)), dtype=float)
        wide = np.flatnonzero(~np.isfinite(arcs))  # posture goals; a touch ends at a surface
        parts, order = [], []
        if len(wide):
            sub = _rows(problems, wide)
            rebuild = cast("Callable[[Any], Body]", type(body))  # a body class takes its config
            thick = rebuild(body.config.model_copy(update={"thickness": max(self.config.margin, body.thickness)}))
            clear = super().plan(thick, task, sub)
            kept = score(body, task, sub, clear, strict=True).outcome == "reached"
            parts.append(clear.subset(kept))
            order.append(wide[kept])
            if progress and kept.any():
                progress(int(kept.sum()))
        rest = np.setdiff1d(np.arange(n), np.concatenate(order) if order else [])
        if len(rest):
            parts.append(super().plan(body, task, _rows(problems, rest), progress))
            order.append(rest)
        merged = Trajectories.concatenate(parts)
        return merged.subset(np.argsort(np.concatenate(order), kind="stable"))


def _rows(problems: Problems, rows: np.ndarray) -> Problems:
    return as_problems({k: np.asarray(v)[rows] for k, v in problems.items()})


@hookimpl
def callosum_planners() -> list[Component]:
    return [
        Component(
            name="nf1-clear",
            factory=NF1ClearPlanner,
            config=NF1ClearConfig,
            summary="nf1-one-arm on a map thickened to a clearance margin where it reaches, the plain map elsewhere.",
        )
    ]

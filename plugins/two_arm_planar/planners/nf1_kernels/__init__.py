"""Numba kernels of the NF1 planner (DESIGN §4), specialised to the two-arm planar body.

They hard-code its four joints (cells are flat indices into the r⁴ grid) and call its
numba geometry (``two_arm_planar.kernels``, ``two_arm_planar.touch``) directly: this is
why they live in the body's package, not with the generic planners. One module per job:

- :mod:`.grid` — the safe-cell map (:class:`Grid`, each cell's free neighbours with it) and its cell arithmetic;
- :mod:`.visibility` — the body's collision geometry (:class:`Geometry`) and lines of sight;
- :mod:`.wavefront` — NF1 values, the fixed-order descent, the cell path to a goal posture
  (a goal's wavefront shared by its tasks), and the per-thread :class:`Work` arrays;
- :mod:`.touch` — per-sensor fields and the path and final adjustment to a touch target (:class:`Touch`);
- :mod:`.smoothing` — the η-step descent toward the furthest visible path point (:class:`Steps`);
- :mod:`.batching` — one plan (``plan_one``) and a parallel batch (``plan_batch``), one wavefront per goal;
- :mod:`.status` — the outcome codes.

The read-only inputs travel as numba named tuples (:class:`Grid`, :class:`Geometry`,
:class:`Touch`, :class:`Steps`). Numba's on-disk cache does not notice edits to a
callee in another module: after changing one of these modules, delete the ``*.nbi`` /
``*.nbc`` files in this folder's ``__pycache__``.
"""

from callosum.plugins.two_arm_planar.planners.nf1_kernels.batching import goal_groups, plan_batch, plan_one
from callosum.plugins.two_arm_planar.planners.nf1_kernels.grid import Grid, cell, centre, grid_of, links_of, sliced
from callosum.plugins.two_arm_planar.planners.nf1_kernels.smoothing import Steps, smooth
from callosum.plugins.two_arm_planar.planners.nf1_kernels.status import (
    BUDGET,
    NO_GOAL_CELL,
    NO_START_CELL,
    OK,
    STATUS_NAMES,
    STUCK,
    UNREACHABLE,
)
from callosum.plugins.two_arm_planar.planners.nf1_kernels.touch import (
    Touch,
    adjust_touch,
    nearest_touch_goals,
    touch_fields,
    touch_path,
)
from callosum.plugins.two_arm_planar.planners.nf1_kernels.visibility import (
    Geometry,
    geometry_of,
    joined,
    linked_cells,
    visible,
)
from callosum.plugins.two_arm_planar.planners.nf1_kernels.wavefront import (
    Work,
    cell_path,
    descend,
    entry_cell,
    goal_front,
    level,
    posture_path,
    wavefront,
    work_arrays,
)

__all__ = [
    "BUDGET",
    "NO_GOAL_CELL",
    "NO_START_CELL",
    "OK",
    "STATUS_NAMES",
    "STUCK",
    "UNREACHABLE",
    "Geometry",
    "Grid",
    "Steps",
    "Touch",
    "Work",
    "adjust_touch",
    "cell",
    "cell_path",
    "centre",
    "descend",
    "entry_cell",
    "geometry_of",
    "goal_front",
    "goal_groups",
    "grid_of",
    "level",
    "links_of",
    "joined",
    "linked_cells",
    "nearest_touch_goals",
    "plan_batch",
    "plan_one",
    "posture_path",
    "sliced",
    "smooth",
    "touch_fields",
    "touch_path",
    "visible",
    "wavefront",
    "work_arrays",
]

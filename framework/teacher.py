"""Teacher trajectories as files: the ``callosum plan`` problems and output formats.

Problems file: the task's problem arrays (posture-to-posture: ``start`` and ``goal``,
(n, 4) degrees). Output file: the problem arrays plus ``goal``, ``trajectories``
(n, T, 4) NaN-padded, ``lengths`` (n,), ``outcome`` (n,) strings and ``thick_contact``
(n,) bool. Strings are stored as fixed-width unicode, so no pickle is ever needed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from framework.atomic import atomic_path
from framework.progress import progress_bar
from framework.scoring import score


def read_problems(task: Any, path: Path) -> dict[str, np.ndarray]:
    """Load and validate a problems file for ``task`` (errors name the file)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read problems file: {exc}") from exc
    return task.load_problems(arrays)


def plan_and_score(body: Any, task: Any, planner: Any, problems: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    n = len(next(iter(problems.values())))
    with progress_bar(n, "planning") as advance:
        traj = planner.plan(body, task, problems, progress=advance)
    return trajectory_arrays(body, task, problems, traj, score(body, task, problems, traj))


def trajectory_arrays(body: Any, task: Any, problems: Mapping[str, np.ndarray], traj: Any, scores: Any) -> dict[str, np.ndarray]:
    """The output-file arrays of any trajectory source (planner or network)."""
    return {
        **problems,
        "goal": task.goal_postures(body, problems),
        "trajectories": traj.postures,
        "lengths": traj.lengths,
        "outcome": scores.outcome.astype(str),
        "thick_contact": scores.thick_contact,
    }


def write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write atomically: an interrupted write never leaves a truncated file behind."""
    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)

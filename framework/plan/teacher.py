"""Teacher trajectories as files: the ``callosum plan`` problems and output formats.

Problems file: the task's problem arrays (posture-to-posture: ``start`` and ``goal``,
(n, 4) degrees). Output file: the problem arrays plus ``goal``, ``trajectories``
(n, T, 4) NaN-padded, ``lengths`` (n,), ``outcome`` (n,) strings and ``thick_contact``
(n,) bool. Strings are stored as fixed-width unicode, so no pickle is ever needed.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Mapping

import numpy as np

from callosum.framework.contracts import problem_arrays
from callosum.framework.store.atomic import atomic_path
from callosum.framework.progress import progress_bar
from callosum.framework.drive.scoring import score

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Planner, Problems, Task
    from callosum.framework.drive.scoring import Scores
    from callosum.framework.drive.trajectories import Trajectories


def read_problems(task: Task, body: Body, path: Path) -> Problems:
    """Load and validate a problems file for ``task`` on ``body``. Refused, with a
    :class:`ValueError` naming the file (and the array, row and values at fault): not an
    ``.npz`` archive, non-numeric arrays, no problems, and postures (``start``, ``goal``)
    outside the joint limits or in contact — a colliding goal would otherwise be scored."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise ValueError(f"{path}: cannot read problems file: {exc}") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: not an .npz archive (one bare array?): write problems with numpy.savez")
    with data:
        arrays = {}
        for name in data.files:
            try:
                arrays[name] = data[name]
            except ValueError as exc:  # object arrays: allow_pickle=False
                raise ValueError(f"{path}: array {name!r}: {exc}") from None
    for name, array in arrays.items():
        if array.dtype.kind not in "biuf":
            raise ValueError(f"{path}: array {name!r} holds {array.dtype} values; problems are numbers")
    try:
        problems = task.load_problems(arrays)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    if len(problems["start"]) == 0:
        raise ValueError(f"{path}: no problems (array 'start' has n = 0)")
    for name in ("start", "goal"):
        if name in problems:
            _check_postures(body, problem_arrays(problems)[name], f"{path}: {name!r}")
    return problems


def _check_postures(body: Body, q: np.ndarray, where: str) -> None:
    """Postures (n, joints) inside the joint limits and free of contact."""
    lo, hi = body.joint_limits
    outside = np.flatnonzero(~body.in_bounds(q))
    if len(outside):
        i = outside[0]
        raise ValueError(
            f"{where} row {i}: {_show(q[i])} lies outside the joint limits [{lo:g}, {hi:g}] ({len(outside)} row(s))"
        )
    _, contact, _ = body.polyline_check(q[:, None, :], np.ones(len(q), dtype=np.int64))
    touching = np.flatnonzero(contact >= 0)
    if len(touching):
        i = touching[0]
        raise ValueError(f"{where} row {i}: {_show(q[i])} is a colliding posture ({len(touching)} row(s))")


def _show(q: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:g}" for v in q) + ")"


def plan_and_score(body: Body, task: Task, planner: Planner, problems: Problems) -> dict[str, np.ndarray]:
    n = len(next(iter(problem_arrays(problems).values())))
    with progress_bar(n, "planning") as advance:
        traj = planner.plan(body, task, problems, progress=advance)
    return trajectory_arrays(body, task, problems, traj, score(body, task, problems, traj))


def trajectory_arrays(
    body: Body, task: Task, problems: Problems, traj: Trajectories, scores: Scores
) -> dict[str, np.ndarray]:
    """The output-file arrays of any trajectory source (planner or network)."""
    return {
        **problem_arrays(problems),
        "goal": task.goal_postures(body, problems),
        "trajectories": traj.postures,
        "lengths": traj.lengths,
        "outcome": scores.outcome.astype(str),
        "thick_contact": scores.thick_contact,
    }


def write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write atomically: an interrupted write never leaves a truncated file behind."""
    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)  # type: ignore[arg-type]  # mypy: a key could be allow_pickle; keys are array names

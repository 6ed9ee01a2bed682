"""Teacher trajectories as files: the ``callosum plan`` problems and output formats.

Problems file: the task's problem arrays (posture-to-posture: ``start`` and ``goal``,
(n, n_joints) degrees). Output file: the problem arrays plus ``goal``, ``trajectories``
(n, T, n_joints) NaN-padded, ``lengths`` (n,), ``outcome`` (n,) strings and ``thick_contact``
(n,) bool. Strings are stored as fixed-width unicode, so no pickle is ever needed.
"""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

import numpy as np

from callosum.framework.contracts import PROBLEM_FIELDS, problem_arrays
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
    outside the joint limits or in contact — a colliding goal would otherwise be scored —
    and so are the goal postures derived from visual ``targets`` (out of reach: no goal;
    both hands on one point: a colliding one). Truncated or corrupt archives and
    single-value (0-d) arrays are refused too, naming the array."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except UNREADABLE as exc:
        raise ValueError(f"{path}: cannot read problems file: {_said(exc)}") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: not an .npz archive (one bare array?): write problems with numpy.savez")
    with data:
        arrays = {}
        for name in data.files:
            try:
                arrays[name] = data[name]
            except UNREADABLE as exc:  # object arrays (allow_pickle=False); a truncated or corrupt member
                raise ValueError(f"{path}: array {name!r}: cannot read it: {_said(exc)}") from None
    for name, array in arrays.items():
        if array.dtype.kind not in "biuf":
            raise ValueError(f"{path}: array {name!r} holds {array.dtype} values; problems are numbers")
        if array.ndim == 0 and name in PROBLEM_FIELDS:
            raise ValueError(
                f"{path}: array {name!r} is a single value (0-d); a problems array has one row per problem"
            )
    try:
        problems = task.load_problems(arrays)
    except (ValueError, TypeError, IndexError, KeyError) as exc:  # a task's check, or what an odd shape broke
        raise ValueError(f"{path}: {_said(exc)}") from None
    if len(problems["start"]) == 0:
        raise ValueError(f"{path}: no problems (array 'start' has n = 0)")
    for name in ("start", "goal"):
        if name in problems:
            _check_postures(body, problem_arrays(problems)[name], f"{path}: {name!r}")
    if "goal" not in problems and "targets" in problems:
        _check_target_goals(task, body, problems, path)
    return problems


UNREADABLE = (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error)
"""What numpy raises for a file that is no (whole) ``.npz`` archive."""


def _said(error: BaseException) -> str:
    said = str(error).strip().splitlines()
    first = said[0] if said else type(error).__name__
    return f"{first} (a truncated or corrupt .npz archive?)" if isinstance(error, zipfile.BadZipFile) else first


def _check_target_goals(task: Task, body: Body, problems: Problems, path: Path) -> None:
    """The goal postures a task derives from visual ``targets`` (hand IK), checked like
    given goals: a row with a present visual target (and no touch target) must get one,
    inside the joint limits and free of contact (two hands on one point collide)."""
    arrays = problem_arrays(problems)
    targets = np.asarray(arrays["targets"], dtype=float)
    mask = np.asarray(arrays.get("target_mask", np.isfinite(targets).all(-1)), dtype=bool)
    visual = mask.any(-1)
    if "target_pos" in arrays:  # a touch row's goal is found by the planner, not derived
        visual &= ~np.isfinite(np.asarray(arrays["target_pos"], dtype=float))
    goals = np.asarray(task.goal_postures(body, problems), dtype=float)
    lost = np.flatnonzero(visual & ~np.isfinite(goals).all(-1))
    if len(lost):
        i = lost[0]
        _, valid = body.hand_ik(np.where(mask[..., None], targets, 0.0)[i : i + 1])
        hands = [h for h, (m, v) in enumerate(zip(mask[i], valid[0])) if m and not v]
        shown = "; ".join(f"{body.effectors[h].name} hand at {_show(targets[i, h])}" for h in hands)
        raise ValueError(
            f"{path}: 'targets' row {i}: {shown or _show(targets[i].ravel())} out of reach (no goal posture "
            f"inside the joint limits) ({len(lost)} row(s))"
        )
    rows = np.flatnonzero(visual)
    _check_postures(body, goals[rows], f"{path}: 'targets'", rows, "the goal posture of its targets ")


def _check_postures(body: Body, q: np.ndarray, where: str, rows: np.ndarray | None = None, what: str = "") -> None:
    """Postures (n, joints) inside the joint limits and free of contact (``rows``: the
    problems' row of each, when ``q`` holds only some)."""
    if not len(q):
        return
    row = (lambda i: int(rows[i])) if rows is not None else int
    lo, hi = body.joint_limits
    outside = np.flatnonzero(~body.in_bounds(q))
    if len(outside):
        i = outside[0]
        raise ValueError(
            f"{where} row {row(i)}: {what}{_show(q[i])} lies outside the joint limits [{lo:g}, {hi:g}] "
            f"({len(outside)} row(s))"
        )
    _, contact, _ = body.polyline_check(q[:, None, :], np.ones(len(q), dtype=np.int64))
    touching = np.flatnonzero(contact >= 0)
    if len(touching):
        i = touching[0]
        raise ValueError(f"{where} row {row(i)}: {what}{_show(q[i])} is a colliding posture ({len(touching)} row(s))")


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

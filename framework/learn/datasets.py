"""Teacher datasets: planner trajectories flattened into training samples, cached by content.

Every training run asks :func:`teacher_dataset` for its data. A dataset is fixed by the
body, task and planner (class and full config), the number of trajectories and the
seed; it is generated once (chunk by chunk, each chunk planned on all cores), stored in
the verified cache and loaded memory-mapped afterwards.

Each sample is one visited posture q of one trajectory, with both teacher forms:
``gradient`` = p − q (−∇V, the feedforward target) and ``delta`` = the next posture
minus q (the recurrent target; 0 at the goal and while holding), plus its
``trajectory`` id and ``step`` number within the trajectory. Network inputs are
encoded from q and the trajectory's problem on demand (:meth:`TeacherDataset.inputs`):
the codes are cheap, and storing them would multiply a 3 M-sample set's size by ~10.
"""

from __future__ import annotations

from dataclasses import dataclass
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel

from callosum.framework.contracts import as_problems, problem_arrays
from callosum.framework.store.cores import borrowing
from callosum.framework.store.cache import cached_arrays
from callosum.framework.progress import progress_bar
from callosum.framework.seeds import dataset_rng
from callosum.framework.provenance import code_of

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Planner, Task
    from callosum.framework.drive.trajectories import Trajectories

FORMAT = 2
CHUNK = 2048  # trajectories planned per call: bounds the padded trajectory buffers


@dataclass(frozen=True)
class TeacherDataset:
    body: Body
    task: Task
    arrays: dict[str, np.ndarray]  # per sample: posture, gradient, delta, trajectory, step

    def __len__(self) -> int:
        return len(self.arrays["posture"])

    @property
    def n_trajectories(self) -> int:
        return len(self.problems["start"])

    @property
    def problems(self) -> dict[str, np.ndarray]:
        return {k[len("problem.") :]: v for k, v in self.arrays.items() if k.startswith("problem.")}

    def inputs(self, rows: np.ndarray | slice) -> np.ndarray:
        """Network inputs (m, n_inputs) for samples ``rows``, encoded on the fly."""
        q = np.asarray(self.arrays["posture"][rows], dtype=float)
        traj = self.arrays["trajectory"][rows]
        problems = {k: v[traj] for k, v in self.problems.items()}
        return self.task.encode(self.body, q, as_problems(problems)).astype(np.float32)


def component_id(obj: Any) -> dict[str, Any]:
    """What identifies a built component in a cache key: its class, its code id
    (:func:`callosum.framework.provenance.code_of`) and full config."""
    config = obj.config.model_dump(mode="json") if isinstance(obj.config, BaseModel) else obj.config
    return {"class": f"{type(obj).__module__}.{type(obj).__qualname__}", "code": code_of(obj), "config": config}


def teacher_dataset(body: Body, task: Task, planner: Planner, n: int, seed: int) -> TeacherDataset:
    """The (cached) teacher dataset of ``n`` planned trajectories of ``task``."""
    if n < 1:
        raise ValueError(f"a teacher dataset needs at least one trajectory (got n={n})")
    meta = {
        "format": FORMAT,
        "n": n,
        "seed": seed,
        "body": body.params_hash(),
        "body_code": code_of(body),
        "task": component_id(task),
        "planner": component_id(planner),
    }
    arrays = cached_arrays("teacher", meta, lambda: _generate(body, task, planner, n, seed), mmap=True)
    return TeacherDataset(body, task, arrays)


def _layout(dataset: TeacherDataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per sample its trajectory and step; per trajectory its number of samples."""
    a = dataset.arrays
    ids, steps = np.asarray(a["trajectory"], dtype=np.int64), np.asarray(a["step"], dtype=np.int64)
    lengths = np.bincount(ids, minlength=dataset.n_trajectories)
    return ids, steps, lengths


def _padded_chunks(dataset: TeacherDataset, postures: np.ndarray) -> Iterator[tuple[int, int, Trajectories]]:
    """Per-sample ``postures`` as NaN-padded trajectories, ``CHUNK`` at a time: (lo, hi, them)."""
    from callosum.framework.drive.trajectories import Trajectories

    ids, steps, lengths = _layout(dataset)
    starts = np.concatenate([[0], np.cumsum(lengths)])
    for lo in range(0, dataset.n_trajectories, CHUNK):
        hi = min(lo + CHUNK, dataset.n_trajectories)
        rows = slice(int(starts[lo]), int(starts[hi]))
        padded = np.full((hi - lo, int(lengths[lo:hi].max()), postures.shape[-1]), np.nan)
        padded[ids[rows] - lo, steps[rows]] = postures[rows]
        yield lo, hi, Trajectories(padded, lengths[lo:hi], int(lengths[lo:hi].max()))


def strict_demonstrations(dataset: TeacherDataset) -> TeacherDataset:
    """The trajectories of ``dataset`` that reach under the task's strict reading, numbered
    anew (``training.strict_teacher``). Why: nf1 bends an idle arm on its way around the
    other and returns it at the goal, and some of its touches land outside half the
    sensor radius; networks copy both without the precision to undo them
    (docs/decisions.md, "Strict teacher")."""
    from callosum.framework.drive.scoring import score

    a = dataset.arrays
    ids, _, _ = _layout(dataset)
    keep = np.zeros(dataset.n_trajectories, dtype=bool)
    for lo, hi, traj in _padded_chunks(dataset, np.asarray(a["posture"])):
        problems = as_problems({k: v[lo:hi] for k, v in dataset.problems.items()})
        keep[lo:hi] = score(dataset.body, dataset.task, problems, traj, strict=True).outcome == "reached"
    if not keep.any():
        raise ValueError("training.strict_teacher: no teacher trajectory reaches under the strict reading")
    sample = keep[ids]
    renumber = np.cumsum(keep) - 1
    arrays = {k: np.asarray(v)[sample] for k, v in a.items() if not k.startswith("problem.")}
    arrays["trajectory"] = renumber[ids[sample]].astype(np.int32)
    arrays.update({f"problem.{k}": np.asarray(v)[keep] for k, v in dataset.problems.items()})
    return TeacherDataset(dataset.body, dataset.task, arrays)


def still_idle_demonstrations(dataset: TeacherDataset) -> TeacherDataset:
    """``dataset`` with each idle joint (its goal angle is its start angle) held at its
    start along the whole trajectory, wherever that path is certified clear and in bounds,
    and the planner's own trajectory elsewhere (``training.still_idle_teacher``). The
    other joints keep their path; steps left without movement are dropped. Why: nf1's
    4-D cell path moves an idle arm (by up to 27.6°) and brings it back, and once it has
    moved, nothing in the input says where its start was (docs/decisions.md)."""
    a, body = dataset.arrays, dataset.body
    ids, _, _ = _layout(dataset)
    start = np.asarray(dataset.problems["start"], dtype=float)
    idle = dataset.task.goal_postures(body, as_problems(dataset.problems)) == start  # NaN goals: False
    q = np.asarray(a["posture"], dtype=float)
    held = np.where(idle[ids], start[ids], q)
    clear = np.zeros(dataset.n_trajectories, dtype=bool)
    for lo, hi, traj in _padded_chunks(dataset, held):
        clear[lo:hi] = body.polyline_check(traj.postures, traj.lengths)[1] < 0
    inside = np.bincount(ids, weights=~body.in_bounds(held), minlength=dataset.n_trajectories) == 0
    use = (clear & inside & idle.any(axis=1))[ids]
    last = np.append(ids[1:] != ids[:-1], True)
    new_q = np.where(use[:, None], held, q)
    delta = np.where(last[:, None], 0.0, np.where(use[:, None], np.roll(new_q, -1, axis=0) - new_q, a["delta"]))
    target = np.where(use[:, None] & idle[ids], start[ids], q + np.asarray(a["gradient"], dtype=float))
    stilled = use & ~last & (np.abs(delta).max(axis=1) == 0) & (np.abs(np.asarray(a["delta"])).max(axis=1) > 0)
    keep = ~stilled
    kept_ids = ids[keep]
    first = np.concatenate([[0], np.cumsum(np.bincount(kept_ids, minlength=dataset.n_trajectories))])[:-1]
    arrays = {k: np.asarray(v)[keep] for k, v in a.items() if not k.startswith("problem.")}
    arrays.update(
        posture=new_q[keep].astype(np.float32),
        delta=delta[keep].astype(np.float32),
        gradient=(target - new_q)[keep].astype(np.float32),
        step=(np.arange(len(kept_ids)) - first[kept_ids]).astype(np.int32),
    )
    arrays.update({f"problem.{k}": np.asarray(v) for k, v in dataset.problems.items()})
    return TeacherDataset(body, dataset.task, arrays)


def _generate(body: Body, task: Task, planner: Planner, n: int, seed: int) -> dict[str, np.ndarray]:
    problems = task.sample(body, n, dataset_rng(seed))
    hold = problems.get("hold", np.zeros(n, dtype=np.int64))
    parts: list[dict[str, np.ndarray]] = []
    with progress_bar(n, "teacher trajectories") as advance:
        for lo in range(0, n, CHUNK):
            rows = slice(lo, min(lo + CHUNK, n))
            with borrowing():
                traj = planner.plan(body, task, as_problems({k: v[rows] for k, v in problem_arrays(problems).items()}))
            parts.append(trajectory_samples(traj, hold[rows], lo))
            advance(rows.stop - lo)
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    out.update({f"problem.{k}": np.asarray(v) for k, v in problem_arrays(problems).items()})
    return out


def trajectory_samples(traj: Trajectories, hold: np.ndarray, first_id: int) -> dict[str, np.ndarray]:
    """Flatten planned trajectories into samples (vectorised), appending the hold steps;
    trajectory ids start at ``first_id``."""
    n, width = traj.lengths.shape[0], traj.postures.shape[1]
    q, p = traj.postures, traj.targets
    joints = q.shape[-1]
    nxt = np.concatenate([q[:, 1:], np.full((n, 1, joints), np.nan)], axis=1)
    last = np.arange(width)[None, :] == (traj.lengths - 1)[:, None]
    delta = np.where(last[..., None], 0.0, nxt - q)
    final = traj.final()
    # hold steps: the final posture repeated, target p = q, no movement
    held = np.arange(int(hold.max(initial=0)))[None, :] < hold[:, None]
    valid = np.arange(width)[None, :] < traj.lengths[:, None]
    index = np.broadcast_to(np.arange(width), (n, width))
    posture = np.concatenate([q[valid], np.repeat(final, hold, axis=0)])
    gradient = np.concatenate([(p - q)[valid], np.zeros((int(hold.sum()), joints))])
    deltas = np.concatenate([delta[valid], np.zeros((int(hold.sum()), joints))])
    ids = np.broadcast_to(np.arange(n)[:, None], (n, width))
    hold_ids = np.broadcast_to(np.arange(n)[:, None], held.shape)[held]
    hold_index = (traj.lengths[:, None] + np.arange(held.shape[1])[None, :])[held]
    order = np.argsort(np.concatenate([ids[valid], hold_ids]), kind="stable")
    return {
        "posture": posture[order].astype(np.float32),
        "gradient": gradient[order].astype(np.float32),
        "delta": deltas[order].astype(np.float32),
        "trajectory": (np.concatenate([ids[valid], hold_ids])[order] + first_id).astype(np.int32),
        "step": np.concatenate([index[valid], hold_index])[order].astype(np.int32),
    }

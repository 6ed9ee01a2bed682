"""Driving the body with a trained network (eq. 2), vectorised over a batch of tasks.

The body moves by its own step dynamics (``Body.step``, :mod:`callosum.framework.effectors`),
by default q(t+1) = q(t) + η·out/|out| if |out| > η, else q(t) + out; a body whose state is
more than its posture (``StatefulBody``: a muscle arm) carries its state through its own
``step_state`` and exposes the postures recorded and scored. A trajectory ends when it
reaches its goal, leaves the joint limits or stops (|out| < ``stop``), or when the step
budget runs out; collisions are left to :func:`callosum.framework.drive.scoring.score`, which checks
every step continuously, exactly as it does for planners. A recurrent network first
settles for ``settle`` steps at the start posture with the target withheld (§4.7).
An evaluation shows its progress (tasks driven to their end) as planning and training
do: a bar on a terminal, off one a plain line every few seconds (:mod:`callosum.framework.progress`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, TYPE_CHECKING

import numpy as np
import torch

from callosum.framework.configs import RolloutConfig
from callosum.framework.contracts import as_problems, problem_arrays
from callosum.framework.effectors import advance, is_stateful
from callosum.framework.network import Network
from callosum.framework.drive.scoring import Scores, score
from callosum.framework.drive.trajectories import Trajectories
from callosum.framework.progress import progress_bar

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Problems, Task


def _rows(problems: Problems, rows: np.ndarray) -> Problems:
    return as_problems({k: v[rows] for k, v in problem_arrays(problems).items()})


def drive(
    model: Network,
    body: Body,
    task: Task,
    problems: Problems,
    cfg: RolloutConfig,
    keep_hidden: int = 0,
    settle: int = 0,
    budget: np.ndarray | None = None,
    strict: bool = False,
    progress: Callable[[int], None] | None = None,
) -> tuple[Trajectories, dict[str, np.ndarray]]:
    """Roll the network out on every problem; also return the hidden activations of the
    first ``keep_hidden`` trajectories, {layer: (k, T, units)}, for recordings (the
    movement steps; the settle steps before them are not kept). ``budget`` (n,) gives
    each task its own step allowance (at most ``cfg.max_steps``); ``strict`` stops a
    trajectory where it is reached under the task's strict reading (``scoring.reached_along``).
    ``progress(k)`` is told each step how many more trajectories ended."""
    traj, acts, _ = drive_from(model, body, task, problems, cfg, None, keep_hidden, settle, budget, strict, progress)
    return traj, acts


@torch.no_grad()
def drive_from(
    model: Network,
    body: Body,
    task: Task,
    problems: Problems,
    cfg: RolloutConfig,
    state: Any = None,
    keep_hidden: int = 0,
    settle: int = 0,
    budget: np.ndarray | None = None,
    strict: bool = False,
    progress: Callable[[int], None] | None = None,
) -> tuple[Trajectories, dict[str, np.ndarray], Any]:
    """:func:`drive` from a given network ``state`` (None: the initial one), also
    returning each trajectory's state at its last step (continuous movement carries it on).

    Each step computes only a working set of rows (:class:`_Working`): the trajectories
    still moving, and the ones kept for the hidden activations. Most end in a fraction
    of the budget while a few use all of it, so stepping every row to the end did several
    times the work (bench/bench_rollouts.py; tests/test_rollout_working_set.py: the same
    trajectories, bit for bit)."""
    model.eval()
    start = np.asarray(problems["start"], dtype=float)
    n = len(start)
    allowed = np.full(n, cfg.max_steps) if budget is None else np.minimum(budget, cfg.max_steps).astype(np.int64)
    postures = np.full((n, int(allowed.max()) + 1, body.n_joints), np.nan)
    postures[:, 0] = start
    q = start.copy()
    lengths = np.ones(n, dtype=np.int64)
    active = np.ones(n, dtype=bool)
    hidden: dict[str, list[np.ndarray]] = {}
    state = model.initial_state(n) if state is None else state
    stateful, body_state = is_stateful(body), None
    if is_stateful(body):  # its state at rest there, and the posture that state exposes (it may round)
        body_state = body.initial_state(start)
        q = body.posture(body_state)
        postures[:, 0] = q
    encode_state = getattr(task, "encode_state", None) if stateful else None

    def encode(at: np.ndarray, shown: Problems) -> torch.Tensor:  # the network's input with the body at ``at``
        x = task.encode(body, at, shown) if encode_state is None else encode_state(body, body_state, shown)
        return torch.from_numpy(x.astype(np.float32))

    if settle:
        resting = encode(q, task.withheld(problems))
        for _ in range(settle):
            _, state, _ = model.step(resting, state)
    holding = getattr(task, "holding", None) if strict else None
    held = np.ones(n, dtype=bool)
    # each trajectory's state where it ended: a tensor state is a copy, updated row by row
    final = state.clone() if torch.is_tensor(state) else state
    work = _Working(n, keep_hidden, shrinks=not stateful and (state is None or torch.is_tensor(state)))
    shown, rows_q, rows_state = problems, q, state  # the working rows' problems, postures and state
    for t in range(int(allowed.max())):
        rows = work.rows
        out, rows_state, layers = model.step(encode(rows_q, shown), rows_state)
        for name, act in layers.items():
            hidden.setdefault(name, []).append(act[:keep_hidden].numpy().copy())
        live = active[rows]
        if is_stateful(body):  # motor commands drive the state; no stop rule
            go = live.copy()
            body_state = body.step_state(body_state, out.numpy())
            rows_q = np.where(go[:, None], body.posture(body_state), rows_q)
        else:
            move = model.degrees(out).double().numpy()
            go = live & ~(np.linalg.norm(move, axis=1) < cfg.stop)
            rows_q = np.where(go[:, None], advance(body, rows_q, move, cfg.eta), rows_q)
        moved = rows[go]
        postures[moved, t + 1] = rows_q[go]
        lengths[moved] = t + 2
        if holding is not None:
            held[rows] &= holding(body, rows_q[:, None], shown)[:, 0]
        reached = task.reached(body, rows_q, shown, strict=strict) & held[rows]
        ended = live & ~(go & ~(~body.in_bounds(rows_q) | reached) & (t + 1 < allowed[rows]))
        active[rows] = live & ~ended
        if progress is not None and ended.any():
            progress(int(ended.sum()))
        if not torch.is_tensor(rows_state):
            final = rows_state
        elif ended.any():
            work.record(final, rows_state, ended)
        if not active.any():
            break
        keep = work.shrink(active)
        if keep is not None:  # fewer rows from the next step on
            rows_q = rows_q[keep]
            shown = _rows(problems, work.rows)
            rows_state = rows_state[torch.from_numpy(keep)] if torch.is_tensor(rows_state) else rows_state
    if progress is not None and active.any():  # none is left once the budget is spent; to be sure
        progress(int(active.sum()))
    width = int(lengths.max())
    acts = {k: _pad_steps(np.stack(v, axis=1), width) for k, v in hidden.items()} if keep_hidden else {}
    if torch.is_tensor(rows_state) and active.any():
        work.record(final, rows_state, active[work.rows])
    return Trajectories(postures[:, :width], lengths, allowed), acts, final


class _Working:
    """The rows :func:`drive_from` steps: all of them at first, then (``shrinks``) only
    those still active, the first ``keep`` (their hidden activity is recorded) and the
    last ``n % BLOCK``, once at most half the working rows are active.

    A network's rows are independent, but a matrix product computes the rows of a
    batch's last partial block of rows by another kernel, whose bits differ. So the
    working set keeps the batch's own tail at its end and is padded with ended rows
    (computed and ignored, as before) to the batch's size modulo :data:`BLOCK`: every
    row then sits in a full block exactly when it did in the whole batch, and gets the
    same bits (tests/test_rollout_working_set.py)."""

    BLOCK = 64

    def __init__(self, n: int, keep: int, shrinks: bool) -> None:
        self.rows = np.arange(n)
        self.forced = (self.rows < keep) | (self.rows >= n - n % self.BLOCK)
        self.shrinks = shrinks

    def shrink(self, active: np.ndarray) -> np.ndarray | None:
        """The working rows to keep (a mask over the current ones), or None to keep all."""
        if not self.shrinks:
            return None
        live = active[self.rows] | self.forced[self.rows]
        size = len(self.rows) - (len(self.rows) - int(live.sum())) // self.BLOCK * self.BLOCK
        if 2 * size > len(self.rows):
            return None
        live[np.flatnonzero(~live)[: size - int(live.sum())]] = True
        self.rows = self.rows[live]
        return live

    def record(self, final: torch.Tensor, state: torch.Tensor, ended: np.ndarray) -> None:
        """Write the working rows that ``ended`` now, at ``state``, into ``final`` (every
        row's state where it ended), in place."""
        final[torch.from_numpy(self.rows[ended])] = state[torch.from_numpy(ended)]


def _pad_steps(acts: np.ndarray, width: int) -> np.ndarray:
    """Activations (k, steps, units) cut or NaN-padded to the postures' ``width``: a
    trajectory that used its whole budget has one more posture than network steps."""
    if acts.shape[1] >= width:
        return acts[:, :width]
    return np.concatenate([acts, np.full((acts.shape[0], width - acts.shape[1], acts.shape[2]), np.nan)], axis=1)


@dataclass
class Evaluation:
    """Scores, final postures and step counts of every task; the first chunk's
    trajectories and hidden activations (enough for recordings); every trajectory, in
    problem order, when asked for (``keep_trajectories``: ``callosum evaluate`` writes them)."""

    scores: Scores
    finals: np.ndarray
    steps: np.ndarray
    first: Trajectories
    hidden: dict[str, np.ndarray]
    moved_by: np.ndarray  # (n, joints) each trajectory's total Δq, degrees
    trajectories: Trajectories | None = None  # every task's, when kept

    @property
    def mean_step(self) -> np.ndarray:
        """The mean movement vector: Δq per step over all steps of all tasks (degrees)."""
        return self.moved_by.sum(axis=0) / max(int(self.steps.sum()), 1)

    def mean_step_ci(self, level: float = 0.95, draws: int = 2000, seed: int = 0) -> np.ndarray:
        """(2, joints) bootstrap interval of :attr:`mean_step`, tasks resampled with
        replacement (the statistic behind "the arms fold" after a lesion)."""
        rng, n, means = np.random.default_rng(seed), len(self.steps), []
        for lo in range(0, draws, 50):  # 50 resamples at a time bounds the index array
            rows = rng.integers(0, n, size=(min(50, draws - lo), n))
            means.append(self.moved_by[rows].sum(axis=1) / np.maximum(self.steps[rows].sum(axis=1), 1)[:, None])
        return np.quantile(np.concatenate(means), [(1 - level) / 2, (1 + level) / 2], axis=0)


def evaluate(
    model: Network,
    body: Body,
    task: Task,
    problems: Problems,
    cfg: RolloutConfig,
    keep_hidden: int = 0,
    settle: int = 0,
    budget: np.ndarray | None = None,
    strict: bool = False,
    keep_trajectories: bool = False,
) -> Evaluation:
    """Drive and score in chunks of ``cfg.chunk`` tasks (bounds the trajectory buffers);
    ``budget`` and ``strict`` as for :func:`drive`, and the scoring reads "reached" the same
    way; ``keep_trajectories`` keeps every task's trajectory (``Evaluation.trajectories``)."""
    n = len(problems["start"])
    parts: list[tuple[np.ndarray, Scores, Trajectories]] = []
    first: tuple[Trajectories, dict[str, np.ndarray]] | None = None
    with progress_bar(n, "evaluating (strict)" if strict else "evaluating") as bar:
        for lo in range(0, n, cfg.chunk):
            rows = np.arange(lo, min(lo + cfg.chunk, n))
            part = _rows(problems, rows)
            traj, acts = drive(
                model,
                body,
                task,
                part,
                cfg,
                keep_hidden if lo == 0 else 0,
                settle,
                None if budget is None else budget[rows],
                strict,
                progress=bar,
            )
            parts.append((rows, score(body, task, part, traj, strict), traj))
            first = first or (traj, acts)
    assert first is not None
    return _gather(parts, n, *first, keep_trajectories)


def evaluate_chained(
    model: Network,
    body: Body,
    task: Task,
    problems: Problems,
    cfg: RolloutConfig,
    chain: int,
    settle: int = 0,
    budget: np.ndarray | None = None,
    strict: bool = False,
    keep_trajectories: bool = False,
) -> Evaluation:
    """Continuous movement, evaluated as continuous (§4.1): problems ``c·chain … c·chain +
    chain − 1`` form chain c (the task's continuous sampler makes each goal the next
    start) and are driven one after another, the network state never reset (settle only
    before the first). Each movement is scored on its own. A movement starts where the
    previous one ended when that one reached its goal, else at its planned start (the body
    is put back; the state is kept). Tasks past the last whole chain are left out.
    ``keep_trajectories`` as for :func:`evaluate`."""
    n_chains = len(problems["start"]) // chain
    parts: list[tuple[np.ndarray, Scores, Trajectories]] = []
    first: Trajectories | None = None
    with progress_bar(n_chains * chain, "evaluating chains (strict)" if strict else "evaluating chains") as bar:
        for lo in range(0, n_chains, max(1, cfg.chunk // chain)):
            chains = np.arange(lo, min(lo + max(1, cfg.chunk // chain), n_chains))
            state, previous = None, None
            for j in range(chain):
                rows = chains * chain + j
                part = _rows(problems, rows)
                if previous is not None:
                    ended, reached = previous[1].final(), previous[0].outcome == "reached"
                    part["start"] = np.where(reached[:, None], ended, part["start"])
                traj, _, state = drive_from(
                    model,
                    body,
                    task,
                    part,
                    cfg,
                    state,
                    settle=settle if j == 0 else 0,
                    budget=None if budget is None else budget[rows],
                    strict=strict,
                    progress=bar,
                )
                previous = (score(body, task, part, traj, strict), traj)
                parts.append((rows, *previous))
                first = first or traj
    assert first is not None
    return _gather(parts, n_chains * chain, first, {}, keep_trajectories)


def _gather(
    parts: list[tuple[np.ndarray, Scores, Trajectories]],
    n: int,
    first: Trajectories,
    hidden: dict[str, np.ndarray],
    keep_trajectories: bool = False,
) -> Evaluation:
    """One :class:`Evaluation` in problem order from scored parts (rows, scores, trajectories);
    with ``keep_trajectories``, every trajectory too (NaN-padded to the longest)."""
    order = np.argsort(np.concatenate([rows for rows, _, _ in parts]), kind="stable")
    scores = Scores(
        *(np.concatenate([getattr(sc, f) for _, sc, _ in parts])[order] for f in Scores.__dataclass_fields__)
    )
    finals = np.concatenate([t.final() for _, _, t in parts])[order]
    steps = np.concatenate([t.steps for _, _, t in parts])[order]
    moved = np.concatenate([np.nansum(np.diff(t.postures, axis=1), axis=1) for _, _, t in parts])[order]
    assert len(steps) == n
    every = Trajectories.concatenate([t for _, _, t in parts]).subset(order) if keep_trajectories else None
    return Evaluation(scores, finals, steps, first, hidden, moved_by=moved, trajectories=every)

"""NF1 for any body: the ``nf1`` planner's algorithm on a configuration-space grid of any
number of joints, through the body's public interface alone (DESIGN §4).

The same algorithm as the two-arm body's numba kernels
(:mod:`callosum.plugins.two_arm_planar.planners.nf1_kernels`), whose plans it reproduces
exactly on that body, with nothing in it about a body's joints or geometry:

- **Grid.** :func:`config_space_map` labels the r^J cells (J = ``body.n_joints``); only
  *safe* cells are free. Cells are flat row-major indices (joint 0 most significant),
  neighbours are ± one stride along a joint: the wavefront and the descent are generic
  in J. Cell centres are ``body.cell_centres``.
- **Onto the grid.** The seeds are the free cells near the goal whose centre the goal
  reaches by a certified straight segment (``body.segment_clear``), searched in the
  goal cell's (2ρ+1)^J neighbourhood for ρ = 1, 2, 3 (the first ρ with any); the start's
  entry cells likewise. Every problem's candidates go to the body in one batched call
  per ρ.
- **Wavefront** (numba, in parallel over problems, per-thread work arrays reused with a
  tag per problem): breadth-first NF1 values from the seeds over free cells (2J face
  neighbours), stopping at the first entry cell dequeued; the fixed-order descent (joints
  0 … J−1, − before +) gives the cell path, whose centres and then the exact goal are the
  path points.
- **Smoothing**: η-steps, each heading for the furthest *visible* path point: the
  pointer advances while the next point is visible from the current posture (or it is
  the goal and the posture sits on the last cell centre, linked to the goal exactly). A
  line of sight is sampled every ``cell_step`` degrees (max-norm) on the grid (each
  sample in a free cell, or in the start's or goal's own cell) and then certified by
  ``body.segment_clear``. A numba kernel walks every problem until it needs a
  certification it has not been given; the Python loop then asks the body for all the
  problems' pending segments (the grid-visible run of path points after the pointer) in
  one batched call, and resumes the kernel. Every step lies on a certified segment, so
  every trajectory is collision-free under ``body.polyline_check``.

Posture goals only: a problem whose goal posture is NaN (a touch target, say) fails with
status :data:`NO_GOAL_POSTURE`. A failed plan is the start posture alone; a plan stopped
by the step budget or stuck keeps the steps it took (as the two-arm kernels do). Statuses
are the two-arm kernels' (``nf1_kernels.status``) plus :data:`NO_GOAL_POSTURE`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Protocol

import numba as nb
import numpy as np

from callosum.framework.drive.trajectories import Trajectories
from callosum.framework.plan.cmaps import config_space_map

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Problems, Task

OK, NO_GOAL_CELL, NO_START_CELL, UNREACHABLE, STUCK, BUDGET, NO_GOAL_POSTURE = 0, 1, 2, 3, 4, 5, 6
STATUS_NAMES = (
    "ok",
    "no free cell visible from goal",
    "no free cell visible from start",
    "goal unreachable on the grid",
    "stuck",
    "step budget used",
    "goal is not a posture",
)
_RUNNING = -1
_MAX_RHO = 3  # the neighbourhoods searched for a posture's linked cells: ρ = 1 … 3
PATH_ROOM = 2  # cell paths are first given room for PATH_ROOM · J · r + 1 cells (longer: asked again)


class NF1Settings(Protocol):
    """The planner config fields read here, ``NF1Config``'s with the same meaning: ``eta``
    the step length (degrees, Euclidean in joint space), ``resolution`` the map's cells per
    joint, ``max_steps`` the step budget per trajectory, ``chunk`` the problems per batch
    (bounds memory), ``cell_step`` the spacing of a line of sight's grid samples (degrees)."""

    @property
    def eta(self) -> float: ...

    @property
    def resolution(self) -> int: ...

    @property
    def max_steps(self) -> int: ...

    @property
    def chunk(self) -> int: ...

    @property
    def cell_step(self) -> float: ...


Csr = tuple[np.ndarray, np.ndarray]
"""Per-problem lists of cells: (ptr (n + 1,), cells); problem i's are ``cells[ptr[i]:ptr[i+1]]``."""


@dataclass(frozen=True)
class Grid:
    """A body's safe-cell map, flattened row-major (joint 0 most significant)."""

    free: np.ndarray  # (r**J,) uint8: 1 = free (safe) cell
    centres: np.ndarray  # (r,) cell centres along every joint (``body.cell_centres``)
    strides: np.ndarray  # (J,) int64: r**(J-1-k), the flat-index step along joint k
    lo: float  # lower joint limit, degrees
    width: float  # cell width, degrees
    r: int  # cells per joint

    @property
    def n_joints(self) -> int:
        return len(self.strides)

    def cell_of(self, q: np.ndarray) -> np.ndarray:
        """Flat cells (n,) of postures (n, J), clipped to the grid (NaN rows: cell 0)."""
        return (self._index(q) * self.strides).sum(axis=-1)

    def _index(self, q: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            idx = np.floor((np.asarray(q, dtype=float) - self.lo) / self.width)
        return np.clip(np.nan_to_num(idx, nan=0.0), 0, self.r - 1).astype(np.int64)


def grid_of(body: Body, resolution: int) -> Grid:
    """The :class:`Grid` of the body's configuration-space map at ``resolution``."""
    cmap = config_space_map(body, resolution)
    n = body.n_joints
    if cmap.labels.shape != (resolution,) * n:
        raise ValueError(
            f"nf1: the map of body {type(body).__name__} has shape {cmap.labels.shape}, "
            f"not {(resolution,) * n} (resolution^n_joints)"
        )
    strides = np.array([resolution ** (n - 1 - k) for k in range(n)], dtype=np.int64)
    centres = np.ascontiguousarray(body.cell_centres(resolution), dtype=float)
    free = np.ascontiguousarray(cmap.free.ravel().astype(np.uint8))
    return Grid(free, centres, strides, float(cmap.lo), float(cmap.width), resolution)


# ---------------------------------------------------------------- grid kernels (numba)


@nb.njit(cache=True, inline="always")
def _cell(x, lo, width, r, strides):
    """The flat cell holding posture x (clipped to the grid)."""
    c = 0
    for k in range(strides.shape[0]):
        i = int(math.floor((x[k] - lo) / width))
        i = min(max(i, 0), r - 1)
        c += i * strides[k]
    return c


@nb.njit(cache=True)
def _grid_visible(q, p, free, lo, width, r, strides, step, allowed_a, allowed_b, x):
    """Do the samples of q→p, every ≤ ``step`` degrees (max-norm), all lie in free cells
    (or in the ``allowed`` cells, the start's and goal's own)? The grid half of a line of
    sight; the body certifies the segment itself."""
    span = 0.0
    for k in range(q.shape[0]):
        span = max(span, abs(p[k] - q[k]))
    n = max(1, int(math.ceil(span / step - 1e-9)))
    for s in range(1, n + 1):
        f = s / n
        for k in range(q.shape[0]):
            x[k] = q[k] + f * (p[k] - q[k])
        c = _cell(x, lo, width, r, strides)
        if free[c] == 0 and c != allowed_a and c != allowed_b:
            return False
    return True


@nb.njit(cache=True)
def _wavefront(free, seeds, entry, tag, r, strides, value, stamp, queue):
    """Breadth-first NF1 values from the seed cells over free cells (2J face neighbours);
    returns the first dequeued cell with ``entry == tag`` (the reachable entry with the
    lowest value), or -1. Cells with ``stamp == tag`` hold valid ``value``s."""
    head = 0
    tail = 0
    for s in range(seeds.shape[0]):
        c = seeds[s]
        if stamp[c] != tag:
            stamp[c] = tag
            value[c] = 0
            queue[tail] = c
            tail += 1
    while head < tail:
        c = queue[head]
        head += 1
        if entry[c] == tag:
            return c
        v = value[c] + 1
        for k in range(strides.shape[0]):
            i = (c // strides[k]) % r
            if i > 0:
                nb_ = c - strides[k]
                if free[nb_] != 0 and stamp[nb_] != tag:
                    stamp[nb_] = tag
                    value[nb_] = v
                    queue[tail] = nb_
                    tail += 1
            if i < r - 1:
                nb_ = c + strides[k]
                if free[nb_] != 0 and stamp[nb_] != tag:
                    stamp[nb_] = tag
                    value[nb_] = v
                    queue[tail] = nb_
                    tail += 1
    return -1


@nb.njit(cache=True)
def _descend(start_cell, tag, r, strides, value, stamp, path):
    """Cells from ``start_cell`` down to a value-0 cell into ``path``, trying joints
    0 … J−1, − before +; returns their number."""
    c = start_cell
    n = 0
    path[n] = c
    n += 1
    while value[c] > 0:
        v = value[c] - 1
        moved = False
        for k in range(strides.shape[0]):
            i = (c // strides[k]) % r
            for d in (-1, 1):
                if (d < 0 and i == 0) or (d > 0 and i == r - 1):
                    continue
                nb_ = c + d * strides[k]
                if stamp[nb_] == tag and value[nb_] == v:
                    c = nb_
                    moved = True
                    break
            if moved:
                break
        path[n] = c
        n += 1
    return n


@nb.njit(cache=True, parallel=True)
def cell_paths(free, r, strides, seed_ptr, seeds, entry_ptr, entries, cap, threads):
    """NF1 cell paths of a batch of problems, in parallel (one set of work arrays per thread).

    Problem i's seeds are ``seeds[seed_ptr[i]:seed_ptr[i+1]]``, its entry cells likewise.
    Returns paths (n, cap) int64 (-1 padded), their cell counts (n,) and statuses (n,); a
    path longer than ``cap`` has its count set but is not written (ask again with a
    larger ``cap``).
    """
    n = seed_ptr.shape[0] - 1
    cells = free.shape[0]
    paths = np.full((n, cap), -1, dtype=np.int64)
    counts = np.zeros(n, dtype=np.int64)
    status = np.zeros(n, dtype=np.int64)
    workers = max(1, min(threads, n))
    for w in nb.prange(workers):
        value = np.zeros(cells, dtype=np.int32)
        stamp = np.zeros(cells, dtype=np.int32)
        entry = np.zeros(cells, dtype=np.int32)
        queue = np.empty(cells, dtype=np.int64)
        for i in range(w, n, workers):
            tag = i + 1
            if seed_ptr[i + 1] == seed_ptr[i]:
                status[i] = NO_GOAL_CELL
            elif entry_ptr[i + 1] == entry_ptr[i]:
                status[i] = NO_START_CELL
            else:
                for s in range(entry_ptr[i], entry_ptr[i + 1]):
                    entry[entries[s]] = tag
                first = _wavefront(
                    free, seeds[seed_ptr[i] : seed_ptr[i + 1]], entry, tag, r, strides, value, stamp, queue
                )
                if first < 0:
                    status[i] = UNREACHABLE
                else:
                    counts[i] = value[first] + 1
                    if counts[i] <= cap:
                        _descend(first, tag, r, strides, value, stamp, paths[i])
    return paths, counts, status


# ------------------------------------------------------------ smoothing kernels (numba)


@nb.njit(cache=True, inline="always")
def _same(a, b):
    for k in range(a.shape[0]):
        if a[k] != b[k]:
            return False
    return True


@nb.njit(cache=True)
def _take_step(i, P, last, q, j, t, status, lengths, out_q, out_p, eta, max_steps):
    """One η-step of problem i toward its path point ``j[i]``; True when its plan is done."""
    jj = j[i]
    tt = t[i]
    dist = 0.0
    for k in range(q.shape[1]):
        dist += (P[i, jj, k] - q[i, k]) ** 2
    dist = math.sqrt(dist)
    out_p[i, tt, :] = P[i, jj]
    done = -1
    if jj == last and dist == 0.0:
        done = OK
    elif dist == 0.0:
        done = STUCK
    elif tt >= max_steps:
        done = BUDGET
    if done >= 0:
        status[i] = done
        lengths[i] = tt + 1
        return True
    if dist <= eta:
        q[i, :] = P[i, jj]
    else:
        for k in range(q.shape[1]):
            q[i, k] += eta * (P[i, jj, k] - q[i, k]) / dist
    t[i] = tt + 1
    out_q[i, tt + 1, :] = q[i]
    return False


@nb.njit(cache=True, parallel=True)
def smooth_walk(
    P, n_pts, allowed, q, j, t, status, lengths, ask_lo, ask_hi, tail, clear, out_q, out_p, grid, step, eta, max_steps
):
    """Walk every running problem (``status == -1``) until it is done or needs segments certified.

    Problem i heads for path point ``j[i]`` of ``P[i, :n_pts[i]]`` from posture ``q[i]``.
    Each step first advances the pointer over the path points visible from ``q[i]``; the
    grid half of visibility is checked here, and the run of grid-visible points after the
    pointer, ``[ask_lo[i], ask_hi[i])``, is left for the body to certify (``tail[i]``: the
    goal follows that run and is linked to the last cell centre, where ``q[i]`` sits).
    Called again with ``clear[i, k]`` the certificates of that run, it resumes.
    """
    free, lo, width, r, strides = grid
    m = q.shape[0]
    for i in nb.prange(m):
        if status[i] != _RUNNING:
            continue
        last = n_pts[i] - 1
        x = np.empty(q.shape[1])
        if ask_hi[i] > ask_lo[i]:  # resume with the certificates asked for
            k = ask_lo[i]
            while k < ask_hi[i] and clear[i, k]:
                k += 1
            j[i] = last if (k == ask_hi[i] and tail[i]) else k - 1
            ask_lo[i] = 0
            ask_hi[i] = 0
            tail[i] = False
            if _take_step(i, P, last, q, j, t, status, lengths, out_q, out_p, eta, max_steps):
                continue
        while True:
            k = j[i] + 1
            linked = False
            while k <= last:
                if k == last and _same(q[i], P[i, k - 1]):  # last cell centre → goal: linked exactly
                    linked = True
                    break
                if not _grid_visible(q[i], P[i, k], free, lo, width, r, strides, step, allowed[i, 0], allowed[i, 1], x):
                    break
                k += 1
            if k > j[i] + 1:
                ask_lo[i] = j[i] + 1
                ask_hi[i] = k
                tail[i] = linked
                break
            if linked:
                j[i] = last
            if _take_step(i, P, last, q, j, t, status, lengths, out_q, out_p, eta, max_steps):
                break


# ---------------------------------------------------------------------- the planner


@lru_cache(maxsize=None)
def _shell(n_joints: int, rho: int) -> np.ndarray:
    """Cell offsets (S, J) at max-norm distance ``rho`` (all of the ρ = 1 cube), in the
    two-arm kernels' order: joint 0's offset varies fastest."""
    side = 2 * rho + 1
    idx = np.arange(side**n_joints)
    off = np.stack([(idx // side**k) % side - rho for k in range(n_joints)], axis=1)
    if rho > 1:
        off = off[np.abs(off).max(axis=1) == rho]  # the inner cells were tried at ρ − 1
    return off.astype(np.int64)


def linked_cells(body: Body, grid: Grid, q: np.ndarray, rows: np.ndarray) -> Csr:
    """Free cells near each posture ``q[i]`` (i in ``rows``) whose centre it reaches by a
    certified straight segment: its cell's (2ρ+1)^J neighbourhood for ρ = 1, 2, 3, the
    first ρ with any. CSR (ptr (n+1,), cells) over all n postures (empty outside ``rows``);
    one batched ``body.segment_clear`` per ρ."""
    n = len(q)
    base = grid._index(q)
    owners, found_cells = [], []
    todo = np.asarray(rows, dtype=np.int64)
    for rho in range(1, _MAX_RHO + 1):
        if not len(todo):
            break
        cand = base[todo][:, None, :] + _shell(grid.n_joints, rho)[None]  # (R, S, J)
        inside = ((cand >= 0) & (cand < grid.r)).all(axis=-1)
        flat = (np.clip(cand, 0, grid.r - 1) * grid.strides).sum(axis=-1)
        ri, si = np.nonzero(inside & (grid.free[flat] != 0))
        if len(ri):
            ok = np.asarray(body.segment_clear(q[todo[ri]], grid.centres[cand[ri, si]]), dtype=bool)
            ri, si = ri[ok], si[ok]
            owners.append(todo[ri])
            found_cells.append(flat[ri, si])
        linked = np.zeros(len(todo), dtype=bool)
        linked[ri] = True
        todo = todo[~linked]
    owner = np.concatenate(owners) if owners else np.zeros(0, dtype=np.int64)
    cells = np.concatenate(found_cells) if found_cells else np.zeros(0, dtype=np.int64)
    order = np.argsort(owner, kind="stable")  # each posture's cells in enumeration order
    ptr = np.zeros(n + 1, dtype=np.int64)
    ptr[1:] = np.cumsum(np.bincount(owner, minlength=n))
    return ptr, np.ascontiguousarray(cells[order])


def _path_points(
    grid: Grid, goals: np.ndarray, seeds: Csr, entries: Csr, threads: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell paths of a batch as path points: (P (n, L, J), n_pts (n,), status (n,))."""
    n, J = goals.shape
    cap = PATH_ROOM * J * grid.r + 1
    paths, counts, status = cell_paths(grid.free, grid.r, grid.strides, *seeds, *entries, cap, threads)
    long = np.flatnonzero(counts > cap)
    if len(long):  # a winding path: ask again for those, with room for the longest
        s, e = _csr_rows(seeds, long), _csr_rows(entries, long)
        more, _, _ = cell_paths(grid.free, grid.r, grid.strides, *s, *e, int(counts.max()), threads)
        paths = np.concatenate([paths, np.full((n, more.shape[1] - cap), -1, dtype=np.int64)], axis=1)
        paths[long] = more
    L = int(counts.max(initial=0)) + 1
    idx = (np.maximum(paths[:, : L - 1], 0)[..., None] // grid.strides) % grid.r
    P = np.empty((n, L, J))
    P[:, : L - 1] = grid.centres[idx]
    n_pts = np.where(status == OK, counts + 1, 1)
    P[np.arange(n), n_pts - 1] = goals
    return np.ascontiguousarray(P), n_pts.astype(np.int64), status


def _csr_rows(csr: Csr, rows: np.ndarray) -> Csr:
    """The lists of ``rows`` alone."""
    ptr, values = csr
    counts = ptr[rows + 1] - ptr[rows]
    new = np.zeros(len(rows) + 1, dtype=np.int64)
    new[1:] = np.cumsum(counts)
    take = np.repeat(ptr[rows] - new[:-1], counts) + np.arange(new[-1])
    return new, np.ascontiguousarray(values[take])


def _plan_batch(
    body: Body, grid: Grid, starts: np.ndarray, goals: np.ndarray, cfg: NF1Settings, threads: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Plans of one batch: postures and targets (n, max_steps + 1, J), lengths and statuses (n,)."""
    n, J = starts.shape
    posture = np.isfinite(goals).all(axis=1)
    seeds = linked_cells(body, grid, goals, np.flatnonzero(posture))
    has_seeds = seeds[0][1:] > seeds[0][:-1]
    entries = linked_cells(body, grid, starts, np.flatnonzero(has_seeds & np.isfinite(starts).all(axis=1)))
    P, n_pts, status = _path_points(grid, np.where(posture[:, None], goals, 0.0), seeds, entries, threads)
    status[~posture] = NO_GOAL_POSTURE
    out_q = np.full((n, cfg.max_steps + 1, J), np.nan)
    out_p = np.full_like(out_q, np.nan)
    out_q[:, 0] = out_p[:, 0] = starts
    lengths = np.ones(n, dtype=np.int64)
    running = status == OK
    status[running] = _RUNNING
    allowed = np.ascontiguousarray(np.stack([grid.cell_of(starts), grid.cell_of(goals)], axis=1))
    q = np.array(starts, dtype=float)
    j, t = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    ask_lo, ask_hi, tail = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=bool)
    clear = np.zeros(P.shape[:2], dtype=np.bool_)
    kernel_grid = (grid.free, grid.lo, grid.width, grid.r, grid.strides)
    while True:
        smooth_walk(
            P, n_pts, allowed, q, j, t, status, lengths, ask_lo, ask_hi, tail, clear, out_q, out_p,
            kernel_grid, cfg.cell_step, cfg.eta, cfg.max_steps,
        )  # fmt: skip
        rows = np.flatnonzero(ask_hi > ask_lo)
        if not len(rows):
            break
        counts = ask_hi[rows] - ask_lo[rows]
        ri = np.repeat(rows, counts)
        ki = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts - ask_lo[rows], counts)
        clear[ri, ki] = np.asarray(body.segment_clear(q[ri], P[ri, ki]), dtype=bool)
    return out_q, out_p, lengths, status


def plan_postures(
    body: Body,
    starts: np.ndarray,
    goals: np.ndarray,
    cfg: NF1Settings,
    progress: Callable[[int], None] | None = None,
) -> tuple[Trajectories, np.ndarray]:
    """NF1 plans from ``starts`` to ``goals`` (n, n_joints) on the body's map: the
    trajectories and each plan's status (n,) (:data:`STATUS_NAMES`)."""
    starts = np.ascontiguousarray(starts, dtype=float)
    goals = np.ascontiguousarray(goals, dtype=float)
    J = body.n_joints
    if starts.ndim != 2 or starts.shape[1] != J or goals.shape != starts.shape:
        raise ValueError(
            f"nf1: starts {starts.shape} and goals {goals.shape} must both be (n, {J}) for body {type(body).__name__}"
        )
    if len(starts) == 0:
        empty = np.zeros((0, 1, J))
        return Trajectories(empty, np.zeros(0, dtype=np.int64), cfg.max_steps, empty.copy()), np.zeros(0, np.int64)
    grid = grid_of(body, cfg.resolution)
    threads = nb.get_num_threads()
    parts, statuses = [], []
    for lo in range(0, len(starts), cfg.chunk):
        hi = min(lo + cfg.chunk, len(starts))
        q, p, lengths, status = _plan_batch(body, grid, starts[lo:hi], goals[lo:hi], cfg, threads)
        width = int(lengths.max())
        parts.append(Trajectories(q[:, :width], lengths, cfg.max_steps, p[:, :width]))
        statuses.append(status)
        if progress:
            progress(hi - lo)
    return Trajectories.concatenate(parts), np.concatenate(statuses)


class NF1GridPlanner:
    """The ``nf1`` planner for any body (posture goals; config as ``nf1``'s, ``touch_offset``
    unused): what ``nf1`` runs for a body other than the two-arm planar one."""

    def __init__(self, config: NF1Settings) -> None:
        self.config = config

    def plan(
        self,
        body: Body,
        task: Task,
        problems: Problems,
        progress: Callable[[int], None] | None = None,
    ) -> Trajectories:
        goals = task.goal_postures(body, problems)
        return plan_postures(body, problems["start"], goals, self.config, progress)[0]

"""The NF1 kernels' shortcuts give the planner's own answers: each cell's free-neighbour
byte (the wavefront's only read of the map), a slice of the map, and a descent that reads
a self-touch field instead of unpacking it (each against the plain construction)."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.framework.plan.cmaps import config_space_map
from callosum.plugins.two_arm_planar.planners import nf1_kernels as K
from callosum.plugins.two_arm_planar.planners.touch_data import touch_data
from helpers import two_arm


def test_links_of_a_small_map_are_its_free_face_neighbours() -> None:
    r = 3
    free = np.zeros((r,) * 4, dtype=np.uint8)
    free[1, 1, 1, 1] = free[0, 1, 1, 1] = free[1, 1, 1, 2] = free[1, 1, 0, 1] = 1
    links = K.links_of(free.ravel(), r).reshape((r,) * 4)
    # the middle cell: down joint 0 (bit 0), down joint 2 (bit 4), up joint 3 (bit 7)
    assert links[1, 1, 1, 1] == (1 << 0) | (1 << 4) | (1 << 7)
    assert links[0, 1, 1, 1] == 1 << 1  # up joint 0 to the middle; nothing below the edge
    assert links[2, 2, 2, 2] == 0  # a corner with no free neighbour
    # every neighbour of the all-free map's corner cell that exists is free: the up bits only
    assert K.links_of(np.ones(r**4, dtype=np.uint8), r)[0] == sum(1 << (2 * k + 1) for k in range(4))


@pytest.fixture(scope="module")
def grid() -> K.Grid:
    return K.grid_of(config_space_map(two_arm(), 32))


def test_the_wavefront_labels_what_a_search_over_the_free_map_labels(grid: K.Grid) -> None:
    """A breadth-first search written from the map itself (numpy, frontier by frontier)
    gives every cell the wavefront's value."""
    r, free = grid.r, grid.free.reshape((32,) * 4).astype(bool)
    seed = int(np.flatnonzero(grid.free)[len(np.flatnonzero(grid.free)) // 2])
    n = grid.free.size
    value, stamp, entry = (np.zeros(n, dtype=np.int32) for _ in range(3))
    queue, place = np.empty(n, np.int64), np.empty(n, np.int32)
    K.wavefront(grid.links, np.array([seed]), 1, entry, 1, r, value, stamp, queue, place, False)
    expected = np.full(free.shape, -1)
    frontier = np.zeros(free.shape, dtype=bool)
    frontier.flat[seed] = True
    d = 0
    while frontier.any():
        expected[frontier] = d
        grown = np.zeros_like(frontier)
        for k in range(4):
            grown[(slice(None),) * k + (slice(1, None),)] |= frontier[(slice(None),) * k + (slice(None, -1),)]
            grown[(slice(None),) * k + (slice(None, -1),)] |= frontier[(slice(None),) * k + (slice(1, None),)]
        frontier = grown & free & (expected < 0)
        d += 1
    np.testing.assert_array_equal(np.where(stamp == 1, value, -1), expected.ravel())


def test_a_slice_keeps_the_moves_inside_it_and_no_cell_outside(grid: K.Grid) -> None:
    fixed = np.array([-1, -1, 12, 20])  # joints 2 and 3 held in cells 12 and 20
    sub = K.sliced(grid, fixed)
    r = grid.r
    masked = np.zeros((r,) * 4, dtype=np.uint8)
    masked[:, :, 12, 20] = grid.free.reshape((r,) * 4)[:, :, 12, 20]
    np.testing.assert_array_equal(sub.free, masked.ravel())
    inside = np.zeros((r,) * 4, dtype=bool)
    inside[:, :, 12, 20] = True
    expected = np.where(inside.ravel(), K.links_of(masked.ravel(), r), 0)  # a plain map of the slice's cells
    np.testing.assert_array_equal(sub.links, expected)
    assert expected.any() and not (sub.links & 0b11110000).any()  # joints 2 and 3 never move


def test_a_descent_reading_a_touch_field_is_the_descent_of_the_field_unpacked() -> None:
    """Down each sensor's field, from cells spread over the plannable ones: the same cells
    as unpacking the field into tagged work arrays (the planner's way before) and
    descending those."""
    body = two_arm()
    data = touch_data(body, 32)
    r, n = 32, data.index.size
    rng = np.random.default_rng(0)
    path_a, path_b = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    no_field, no_index = np.empty(0, dtype=np.uint8), np.empty(0, dtype=np.int32)
    compared = 0
    for sensor in rng.choice(len(data.fields), 4, replace=False):
        field = data.fields[sensor]
        plannable = data.index >= 0
        value = np.where(plannable, field[np.maximum(data.index, 0)], 255).astype(np.int32)
        stamp = np.where(plannable & (value != 255), 7, 0).astype(np.int32)
        labelled = np.flatnonzero(stamp == 7)
        for start in rng.choice(labelled, 25, replace=False):
            assert K.level(start, 7, value, stamp, field, data.index) == value[start]
            m = K.descend(start, 7, r, value, stamp, field, data.index, path_a)
            m_unpacked = K.descend(start, 7, r, value, stamp, no_field, no_index, path_b)
            assert m == m_unpacked == value[start] + 1
            np.testing.assert_array_equal(path_a[:m], path_b[:m])
            compared += 1
    assert compared == 100


def _cell_path_before(start: np.ndarray, goal: np.ndarray, grid: K.Grid, work: K.Work, tag: int) -> tuple:
    """A posture plan's cell path as the planner made it before: every cell its start
    links to certified first (``linked_cells``), the wavefront stopping at the first."""
    pts, x, cen, cand = np.empty((6, 2)), np.empty(4), np.empty(4), np.empty(7**4, dtype=np.int64)
    geom = K.geometry_of(two_arm())
    n_goal = K.linked_cells(goal, grid, geom, pts, x, cen, cand)
    if n_goal == 0:
        return 0, K.NO_GOAL_CELL, ()
    seeds = cand[:n_goal].copy()
    n_start = K.linked_cells(start, grid, geom, pts, x, cen, cand)
    if n_start == 0:
        return 0, K.NO_START_CELL, ()
    work.entry[cand[:n_start]] = tag
    first = K.wavefront(
        grid.links, seeds, n_goal, work.entry, tag, grid.r, work.value, work.stamp, work.queue, work.place, True
    )
    if first < 0:
        return 0, K.UNREACHABLE, ()
    no_field, no_index = np.empty(0, dtype=np.uint8), np.empty(0, dtype=np.int32)
    n = K.descend(first, tag, grid.r, work.value, work.stamp, no_field, no_index, work.path)
    return n, K.OK, tuple(work.path[:n])


def _cell_path(start: np.ndarray, goal: np.ndarray, grid: K.Grid, work: K.Work, tag: int) -> tuple:
    scratch = (np.empty((6, 2)), np.empty(4), np.empty(4), np.empty(7**4, dtype=np.int64))
    n, status, _ = K.posture_path(start, goal, tag, grid, K.geometry_of(two_arm()), work, np.empty(4), scratch)
    return n, status, tuple(work.path[:n]) if status == K.OK else ()


def _without_cube(grid: K.Grid, q: np.ndarray, rho: int, keep: int = -1) -> K.Grid:
    """``grid`` with the cells within max-norm ``rho`` of q's cell blocked (but those
    within ``keep``, an island cut off from the rest)."""
    r = grid.r
    free = grid.free.reshape((r,) * 4).copy()
    base = [int(i) for i in np.clip(np.floor((q - grid.lo) / grid.width), 0, r - 1)]
    around = np.stack(np.meshgrid(*[np.arange(r)] * 4, indexing="ij"))
    distance = np.abs(around - np.array(base)[:, None, None, None, None]).max(axis=0)
    kept = free & (distance <= keep)
    free[distance <= rho] = 0
    free |= kept
    flat = np.ascontiguousarray(free.ravel())
    return K.Grid(flat, K.links_of(flat, r), grid.lo, grid.width, r)


def test_a_plan_certifies_its_start_cells_as_met_with_the_paths_of_certifying_all_first(
    grid: K.Grid, hard_problems: dict[str, np.ndarray]
) -> None:
    """From the tasks' starts and from postures part-way to the goal; and where the start's
    nearest cells are blocked (its cells then two and three cells away), where none of
    them is free (no start cell) and where they are an island (unreachable)."""
    work = K.work_arrays(grid.free.size)
    starts, goals = hard_problems["start"], hard_problems["goal"]
    tag, seen = 1, set()
    cases = [(s, g, grid) for s, g in zip(starts, goals)]
    cases += [(0.6 * s + 0.4 * g, g, grid) for s, g in zip(starts, goals)]
    s, g = starts[0], goals[0]
    cases += [(s, g, _without_cube(grid, s, 1)), (s, g, _without_cube(grid, s, 2))]
    cases += [(s, g, _without_cube(grid, s, 3)), (s, g, _without_cube(grid, s, 3, keep=1))]
    for start, goal, where in cases:
        got, expected = _cell_path(start, goal, where, work, tag), _cell_path_before(start, goal, where, work, tag + 1)
        assert got == expected
        seen.add(got[1])
        tag += 2
    assert seen == {K.OK, K.NO_START_CELL, K.UNREACHABLE}

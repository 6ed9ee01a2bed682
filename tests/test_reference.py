"""The numba kernels agree with the independent plain-numpy reference (the test oracle)."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.framework.plan.cmaps import config_space_map
from callosum.plugins.two_arm_planar.planners import nf1_kernels as NK
from callosum.plugins.two_arm_planar import kernels as K
from callosum.plugins.two_arm_planar import reference as R


def test_clearance_matches_reference(body):
    rng = np.random.default_rng(7)
    q = np.vstack(
        [
            [[100, 80, 100, 80], [90, 180, 90, 180]],
            rng.uniform(20, 180, (19_000, 4)),
            rng.normal((100, 80, 100, 80), 20, (1_000, 4)),  # the hard region, many contacts
        ]
    )
    numba_c = K.clearance_batch(np.ascontiguousarray(q), body.length, K.PAIRS)
    np.testing.assert_allclose(numba_c, R.clearance(q), rtol=0, atol=1e-9)
    np.testing.assert_allclose(R.clearance(q[:2]), [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(R.forward(q), body.forward(q), atol=1e-12)


def test_reference_segment_distance_cases():
    p = lambda *xy: np.array(xy, dtype=float)  # noqa: E731
    assert R.segment_distance(p(0, 0), p(2, 0), p(1, -1), p(1, 1)) == 0.0  # crossing
    assert R.segment_distance(p(0, 0), p(2, 0), p(1, 0), p(3, 0)) == 0.0  # collinear overlap
    assert R.segment_distance(p(0, 0), p(1, 0), p(2, 0), p(3, 0)) == pytest.approx(1.0)  # collinear apart
    assert R.segment_distance(p(0, 0), p(1, 0), p(0.5, 0.3), p(0.5, 2)) == pytest.approx(0.3)  # T, apart
    assert R.segment_distance(p(0, 0), p(1, 0), p(0.5, 0.0), p(0.5, 2)) == 0.0  # T, touching


@pytest.mark.parametrize("resolution", [12, 32])
def test_grid_labels_match_reference(body, resolution):
    centres = body.cell_centres(resolution)
    numba_labels = K.grid_labels(centres, body.length, body.thickness, K.PAIRS)
    np.testing.assert_array_equal(numba_labels, R.grid_labels(centres, body.length, body.thickness))


def test_wavefront_matches_reference(body, hard_problems):
    cmap = config_space_map(body, 32)
    free = np.ascontiguousarray(cmap.free.ravel().astype(np.uint8))
    goal = int(np.ravel_multi_index(cmap.cell_of(hard_problems["goal"][0]), cmap.free.shape))
    assert free[goal]
    n = free.size
    value, stamp, entry = (np.zeros(n, dtype=np.int32) for _ in range(3))
    queue, place = np.empty(n, np.int64), np.empty(n, np.int32)
    NK.wavefront(NK.links_of(free, 32), np.array([goal]), 1, entry, 1, 32, value, stamp, queue, place, False)
    expected = R.wavefront(cmap.free, np.array([goal])).ravel()
    np.testing.assert_array_equal(np.where(stamp == 1, value, -1), expected)


def test_reference_plan_reaches_goal_without_collision(body, hard_problems):
    cmap = config_space_map(body, 32)
    for i in range(2):
        start, goal = hard_problems["start"][i], hard_problems["goal"][i]
        qs, ps, status = R.plan_one(start, goal, cmap.free, cmap.lo, cmap.width)
        assert status == R.OK
        np.testing.assert_array_equal(qs[0], start)
        np.testing.assert_array_equal(qs[-1], goal)
        assert np.all(np.linalg.norm(np.diff(qs, axis=0), axis=1) <= 1.0 + 1e-9)
        min_c, first_hit, _ = body.polyline_check(qs[None], np.array([len(qs)]))
        assert first_hit[0] == -1 and min_c[0] > 0

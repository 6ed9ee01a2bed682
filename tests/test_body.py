"""The two-arm planar body: kinematics and classification against hand-computed postures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plugins.two_arm_planar.body import COLLIDING, NEAR, OUT_OF_BOUNDS, SAFE, TwoArmPlanar, TwoArmPlanarConfig

# Right arm leaning left so that its tip F sits at (0.1, 2 sin θ3), 0.1 from the left arm.
LEAN = math.degrees(math.acos(0.45))


def test_forward_kinematics_hand_computed(body):
    pts = body.forward(np.array([90.0, 90.0, 90.0, 90.0]))
    # B straight ahead of C, forearm folded inward to the midline; mirrored on the right.
    np.testing.assert_allclose(pts, [[1, 1], [0, 1], [0, 0], [1, 0], [1, 1], [0, 1]], atol=1e-12)
    pts = body.forward(np.array([180.0, 180.0, 180.0, 180.0]))
    np.testing.assert_allclose(pts, [[-2, 0], [-1, 0], [0, 0], [1, 0], [2, 0], [3, 0]], atol=1e-12)


def test_calibration_postures(body):
    q = np.array([[100, 80, 100, 80], [90, 180, 90, 180]], dtype=float)
    pts = body.forward(q[0])
    assert pts[0, 1] == pytest.approx(pts[1, 1]) and pts[5, 1] == pytest.approx(pts[4, 1])  # forearms level
    np.testing.assert_array_equal(body.classify(q), [COLLIDING, SAFE])
    np.testing.assert_allclose(body.clearance(q), [0.0, 1.0], atol=1e-12)


def test_near_and_out_of_bounds(body):
    q = np.array([[90, 180, LEAN, 180], [10, 90, 90, 180], [90, 180, 90, 181]])
    np.testing.assert_allclose(body.clearance(q[:1]), [0.1], atol=1e-12)
    np.testing.assert_array_equal(body.classify(q), [NEAR, OUT_OF_BOUNDS, OUT_OF_BOUNDS])


def test_thickness_is_a_parameter():
    thin = TwoArmPlanar(TwoArmPlanarConfig(thickness=0.05))
    assert thin.classify(np.array([90, 180, LEAN, 180.0])) == SAFE
    assert thin.params_hash() != TwoArmPlanar(TwoArmPlanarConfig()).params_hash()


def test_segment_length_scales_geometry():
    big = TwoArmPlanar(TwoArmPlanarConfig(segment_length=2.0, thickness=1 / 3))
    assert big.clearance(np.array([90, 180, 90, 180.0])) == pytest.approx(2.0)


def test_adjacent_segments_are_not_checked(body):
    # Fully folded elbows lay forearm on upper arm: adjacent, hence not a collision.
    assert body.classify(np.array([160, 20, 160, 20.0])) != COLLIDING


def test_batch_of_a_million(body):
    q = np.random.default_rng(0).uniform(20, 180, size=(1_000_000, 4))
    codes = body.classify(q)
    assert codes.shape == (1_000_000,)
    assert set(np.unique(codes)) <= {SAFE, NEAR, COLLIDING}
    assert 0.2 < np.mean(codes == SAFE) < 0.9


def test_config_rejects_impossible_limits():
    with pytest.raises(ValueError, match="joint_min"):
        TwoArmPlanarConfig(joint_min=150, joint_max=100)


def test_polyline_check_finds_crossing(body):
    # Both ends safe; the straight line between them passes the forearms through each other.
    start, goal = np.array([120, 60, 100, 110.0]), np.array([100, 110, 120, 60.0])
    assert body.classify(np.stack([start, goal])).tolist() == [SAFE, SAFE]
    min_c, hit = body.polyline_check(np.stack([start, goal])[None], np.array([2]))
    assert min_c[0] <= 1e-12 and hit[0] == 1
    # The same path split into 1° steps reports the first colliding step, not the last.
    dense = np.linspace(start, goal, 81)
    clear = body.clearance(dense)
    _, hit = body.polyline_check(dense[None], np.array([81]))
    assert 0 < hit[0] <= int(np.argmax(clear <= 1e-12))
    assert body.polyline_check(dense[:3][None], np.array([3]))[1][0] == -1


def test_polyline_check_samples_finely(body):
    # A single 40° step whose ends are both safe but which sweeps through a collision.
    a, b = np.array([90, 90, 130, 40.0]), np.array([90, 90, 50, 140.0])
    dense_min = body.clearance(np.linspace(a, b, 4001)).min()
    min_c, _ = body.polyline_check(np.stack([a, b])[None], np.array([2]))
    assert min_c[0] == pytest.approx(dense_min, abs=0.01)

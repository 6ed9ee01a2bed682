"""The two-arm planar body: kinematics and classification against hand-computed postures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from callosum.plugins.two_arm_planar import reference as R
from callosum.plugins.two_arm_planar.body import COLLIDING, NEAR, OUT_OF_BOUNDS, SAFE, TwoArmPlanar, TwoArmPlanarConfig
from callosum.plugins.two_arm_planar.kernels import SWEEP_TOL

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
    min_c, hit, thick = body.polyline_check(np.stack([start, goal])[None], np.array([2]))
    assert min_c[0] <= SWEEP_TOL and hit[0] == 1 and thick[0]
    # The same path split into 1° steps reports the first colliding step, not the last.
    dense = np.linspace(start, goal, 81)
    clear = body.clearance(dense)
    _, hit, _ = body.polyline_check(dense[None], np.array([81]))
    assert 0 < hit[0] <= int(np.argmax(clear <= 1e-12))
    assert body.polyline_check(dense[:3][None], np.array([3]))[1][0] == -1


def test_polyline_check_sweeps_a_long_step(body):
    # A single 40° step whose ends are both safe but which sweeps through a collision.
    a, b = np.array([92, 104, 122, 58.0]), np.array([77, 68, 162, 52.0])
    assert body.clearance(np.stack([a, b])).min() > 0.15
    assert body.clearance(np.linspace(a, b, 4001)).min() <= 1e-12
    _, hit, thick = body.polyline_check(np.stack([a, b])[None], np.array([2]))
    assert hit[0] == 1 and thick[0]
    assert not body.segment_clear(a, b)[0]


# The left hand tip A touches the right forearm's line tangentially: B lies exactly one
# segment from the line through E and F, and the forearm points straight at it (found by
# bisection on θ1 for θ3, θ4 = 80°, 160°). Turning the left elbow either way lifts the tip
# off by L(1 − cos δ), so the contact exists at this one posture only.
GRAZE = np.array([107.99215914635303, 102.00784085364697, 80.0, 160.0])


def test_glancing_contact_a_sampler_misses_is_caught(body):
    assert R.pair_distances(GRAZE)[2] < 1e-12  # AB–EF touch at the graze
    a, b = GRAZE + [0, -0.15, 0, 0], GRAZE + [0, 0.35, 0, 0]
    sampled = np.vstack([a, R._samples(a, b, 0.25)])  # what the 0.25° sampler looked at
    assert R.clearance(sampled).min() > 1e-6  # ... and it saw no contact
    _, hit, _ = body.polyline_check(np.stack([a, b])[None], np.array([2]))
    assert hit[0] == 1
    assert not body.segment_clear(a, b)[0] and not R.segment_clear(a, b)
    # Moving the shoulder 0.01° either way makes the tip pass just clear of the line or
    # cut through it; the sweep agrees with a 20,000-sample check in both cases.
    verdicts = []
    for shift in (-0.01, 0.01):
        sa, sb = a + [shift, 0, 0, 0], b + [shift, 0, 0, 0]
        touches = R.clearance(np.linspace(sa, sb, 20001)).min() <= 1e-9
        assert body.segment_clear(sa, sb)[0] == (not touches) == R.segment_clear(sa, sb)
        verdicts.append(touches)
    assert sorted(verdicts) == [False, True]


def test_certified_check_agrees_with_dense_sampling(body, hard_problems):
    # Random 1° paths: wherever a dense sampler finds contact, so does the sweep, and the
    # sweep's thick-contact flag matches dense sampling up to grazes finer than the grid.
    rng = np.random.default_rng(3)
    start = hard_problems["start"][:300]
    goal = np.clip(start + rng.normal(0, 25, start.shape), 20, 180)
    steps = np.linspace(0, 1, 41)[None, :, None]
    traj = start[:, None] + steps * (goal - start)[:, None]
    _, hit, thick = body.polyline_check(traj, np.full(len(traj), 41))
    fine = np.linspace(0, 1, 4001)[None, :, None]
    dense = body.clearance(start[:, None] + fine * (goal - start)[:, None])
    assert np.all(hit[dense.min(axis=1) <= 1e-12] >= 0)
    assert np.all(thick[dense.min(axis=1) < body.thickness])
    assert (hit >= 0).sum() > 10

"""The plugin's own tests: callosum's contract check, and answers worked out by hand."""

import numpy as np
import pytest

from callosum.api import COLLIDING, NEAR, SAFE, check_component


@pytest.fixture(scope="module")
def body():
    return check_component("body", "reacher-with-post")  # the whole body contract, then the body


def test_a_straight_arm_points_along_the_shoulder(body):
    points = body.forward(np.array([[90.0, 180.0], [180.0, 180.0]]))  # hand, elbow, shoulder
    assert np.allclose(points[0], [[0, 2], [0, 1], [0, 0]])
    assert np.allclose(points[1], [[-2, 0], [-1, 0], [0, 0]])


def test_clearance_is_the_distance_to_the_post(body):
    # pointing left, the nearest point of the arm is the shoulder: |(0.2, 1.3)| − 0.3
    assert body.clearance(np.array([180.0, 180.0])) == pytest.approx(np.hypot(0.2, 1.3) - 0.3)
    assert body.classify(np.array([180.0, 180.0])) == SAFE


def test_a_forearm_tangent_to_the_post_touches_it(body):
    # upper arm straight up, forearm level: the forearm (0, 1)–(1, 1) passes 0.3 below the centre (0.2, 1.3)
    assert body.clearance(np.array([90.0, 90.0])) == pytest.approx(0.0, abs=1e-12)
    assert body.classify(np.array([[90.0, 90.0], [90.0, 91.0], [90.0, 89.0]])).tolist() == [COLLIDING, COLLIDING, NEAR]
    assert body.clearance(np.array([90.0, 89.0])) > 0


def test_hand_ik_inverts_forward(body):
    q, valid = body.hand_ik(np.array([[[1.0, 1.0]], [[0.0, 2.0]], [[0.0, 2.5]], [[1.0, -1.0]]]))
    assert np.allclose(q[:2], [[90.0, 90.0], [90.0, 180.0]])
    assert valid[:, 0].tolist() == [True, True, False, False]  # out of reach; below the shoulder's limit


def test_the_continuous_check_finds_contact_between_clear_postures(body):
    qa, qb = np.array([[60.0, 100.0]]), np.array([[140.0, 100.0]])  # the forearm sweeps through the post
    assert body.classify(np.concatenate([qa, qb])).tolist() == [SAFE, SAFE]
    assert body.classify(np.array([100.0, 100.0])) == COLLIDING
    assert not body.segment_clear(qa, qb)[0]
    _, first, thick = body.polyline_check(np.stack([qa, qb], axis=1), np.array([2]))
    assert first[0] == 1 and thick[0]  # the step ending at posture 1 reaches contact
    clear, first, thick = body.polyline_check(np.array([[[170.0, 170.0], [160.0, 175.0]]]), np.array([2]))
    assert first[0] == -1 and not thick[0] and clear[0] > body.thickness
    assert body.segment_clear(np.array([[170.0, 170.0]]), np.array([[160.0, 175.0]]))[0]


def test_a_third_of_the_grid_is_near_or_colliding(body):
    labels = body.grid_labels(32)
    assert labels.shape == (32, 32)
    assert 0.1 <= (labels != SAFE).mean() <= 0.4
    assert body.touch_bits(labels).shape == (32 * 32, 0)

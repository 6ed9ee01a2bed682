"""Touch sensors, the somatotopic surface and the self-touch test (DESIGN §3)."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.plugins.two_arm_planar import touch as T
from helpers import two_arm

R = 1 / 6


def _right_hand_at(body, left: tuple[float, float], tip: tuple[float, float]) -> np.ndarray:
    """A posture with the given left arm and the right hand tip F placed by IK."""
    q, valid = body.hand_ik(np.array([[[0.0, 0.0], tip]]))
    assert valid[0, 1], "tip unreachable for the right arm"
    return np.array([[*left, *q[0, 2:]]])


def test_sensor_layout():
    arcs = T.sensor_arcs()
    assert len(arcs) == T.N_SENSORS == 56
    np.testing.assert_allclose(arcs[:3], [1 / 16, 3 / 16, 5 / 16])
    np.testing.assert_allclose(arcs[-1], 7 - 1 / 16)
    assert T.nearest_sensor(arcs).tolist() == list(range(56))
    assert T.nearest_sensor(np.array([0.0, 3.07, 7.0])).tolist() == [0, 24, 55]
    assert [T.nearest_sensor_index(s) for s in (0.0, 3.07, 7.0)] == [0, 24, 55]


def test_surface_walk_with_straight_arms(body):
    # Arms straight ahead: A=(0,2) B=(0,1) C=(0,0) D=(1,0) E=(1,1) F=(1,2).
    pts = body.forward(np.array([90, 180, 90, 180.0]))
    cases = {  # s: (point, outward normal)
        0.5: ((0, 1.5), (-1, 0)),  # outer AB, halfway from B to A, faces away from the midline
        1.25: ((0, 1.75), (1, 0)),  # inner AB walked from A back to B
        2.5: ((0, 0.5), (1, 0)),  # inner BC faces the midline
        3.5: ((0.5, 0), (0, 1)),  # front of CD
        4.5: ((1, 0.5), (-1, 0)),  # inner DE
        5.5: ((1, 1.5), (-1, 0)),  # inner EF from E to F
        6.25: ((1, 1.75), (1, 0)),  # outer EF walked from F back to E
    }
    s = np.array(list(cases))
    point, normal = T.surface_frame(np.broadcast_to(pts, (len(s), 6, 2)), s)
    np.testing.assert_allclose(point, [c[0] for c in cases.values()], atol=1e-12)
    np.testing.assert_allclose(normal, [c[1] for c in cases.values()], atol=1e-12)


def test_sensor_table(body):
    table = T.sensor_table(body.forward(np.array([90, 180, 90, 180.0])))
    assert len(table["arc"]) == 56
    assert (table["segment"] == "CD").sum() == 8 and (table["segment"] == "AB").sum() == 16
    assert (table["side"] == "outer").sum() == 16  # both forearms' outer sides only
    np.testing.assert_allclose(table["centre"][24], [1 / 16, 0], atol=1e-12)  # first CD sensor
    np.testing.assert_allclose(table["normal"][24], [0, 1], atol=1e-12)  # faces the front
    np.testing.assert_allclose(np.linalg.norm(table["normal"], axis=1), 1)


def test_touching_inner_upper_arm(body):
    # Left arm straight ahead; right hand tip 0.08 in front of the left upper arm's inner side.
    q = _right_hand_at(body, (90, 180), (0.08, 0.4375))
    assert body.clearance(q)[0] > 0
    s = np.array([2.5625])  # sensor 20's centre: inner BC at (0, 0.4375)
    assert T.touching_tip(body.forward(q), s, R).tolist() == [5]
    # the same spot on the outer side of the body segment, or a far target, is not touched
    assert T.touching_tip(body.forward(q), np.array([0.3]), R).tolist() == [-1]


def test_touch_from_below_does_not_count(body):
    # Left forearm level (θ1=100, θ2=80): inner AB faces down, outer AB faces up.
    q = _right_hand_at(body, (100, 80), (0.33, 0.90))  # right tip just *below* the forearm
    pts = body.forward(q)
    assert body.clearance(q)[0] > 0
    assert abs(pts[0, 1, 1] - pts[0, 0, 1]) < 1e-12  # forearm horizontal
    a_x, b_x = pts[0, 0, 0], pts[0, 1, 0]
    below_target = np.array([1 + (a_x - 0.33)])  # inner AB (walked A→B) right above the tip
    above_target = np.array([0.33 - b_x])  # outer AB (walked B→A) at the same place
    assert T.touching_tip(pts, below_target, R).tolist() == [5]
    assert T.touching_tip(pts, above_target, R).tolist() == [-1]  # from below: not a touch


def test_body_segment_may_be_touched_by_either_hand(body):
    q, valid = body.hand_ik(np.array([[[0.5, 0.08], [0.5, 0.08]]]))
    assert valid.all()
    left_touch = np.array([[*q[0, :2], 90.0, 180.0]])  # left hand just in front of CD's middle
    right_touch = np.array([[90.0, 180.0, *q[0, 2:]]])  # the mirror image
    s = np.array([3.5])
    assert body.clearance(np.concatenate([left_touch, right_touch])).min() > 0
    assert T.touching_tip(body.forward(left_touch), s, R).tolist() == [0]
    assert T.touching_tip(body.forward(right_touch), s, R).tolist() == [5]
    # the right arm's inner side is for the left hand only
    assert T.touching_tip(body.forward(right_touch), np.array([4.1]), R).tolist() == [-1]


def test_numba_touch_test_matches_numpy(body):
    rng = np.random.default_rng(7)
    q = rng.uniform(20, 180, size=(3000, 4))
    s = rng.uniform(0, 7, size=3000)
    pts = body.forward(q)
    vec = T.touching_tip(pts, s, R)
    frame = np.empty(4)
    scalar = [T.touches_point(np.ascontiguousarray(pts[i]), s[i], R, frame) for i in range(3000)]
    np.testing.assert_array_equal(vec, scalar)
    assert (vec >= 0).sum() > 10


def test_hand_ik_inverts_forward_kinematics(body):
    q = np.random.default_rng(3).uniform(20, 180, size=(5000, 4))
    tips = body.forward(q)[:, [0, 5]]
    back, valid = body.hand_ik(tips)
    assert valid.all()
    np.testing.assert_allclose(back, q, atol=1e-7)
    _, valid = body.hand_ik(np.array([[[5.0, 0.0], [0.0, 1.0]]]))
    assert valid.tolist() == [[False, True]]


@pytest.mark.parametrize("sensor", [0, 20, 27, 50])
def test_touch_grid_agrees_with_the_vectorised_test(body, sensor):
    from callosum.framework.plan.cmaps import config_space_map

    cmap = config_space_map(body, 10)
    bits = body.touch_bits(cmap.labels)
    idx = np.stack(np.meshgrid(*[np.arange(10)] * 4, indexing="ij"), -1).reshape(-1, 4)
    q = cmap.centre(idx)
    s = np.full(len(q), T.sensor_arcs()[sensor])
    expected = (T.touching_tip(body.forward(q), s, R) >= 0) & (cmap.labels.ravel() != 2)
    assert bits.shape == (10**4, 1)  # 56 sensors: one mask word per cell
    np.testing.assert_array_equal((bits[:, 0] >> np.uint64(sensor)) & np.uint64(1), expected.astype(np.uint64))


def test_the_body_serves_its_touch_surface(body):
    """Tasks ask the body (``TouchBody``), not ``two_arm_planar.touch``: same answers."""
    from callosum.framework.contracts import TouchBody
    from callosum.plugins.tasks.self_touching import SelfTouching, SelfTouchingConfig

    assert isinstance(body, TouchBody) and body.arc_length == T.ARC_LENGTH
    rng = np.random.default_rng(0)
    q = rng.uniform(20, 180, size=(50, 4))
    s = rng.uniform(0, T.ARC_LENGTH, size=50)
    for radius in (R, R / 2, 1.0):
        np.testing.assert_array_equal(body.touching_tip(q, s, radius), T.touching_tip(body.forward(q), s, radius))
    for mine, theirs in zip(body.surface_frame(body.forward(q), s), T.surface_frame(body.forward(q), s)):
        np.testing.assert_array_equal(mine, theirs)
    task = SelfTouching(SelfTouchingConfig(arc_length=6.0), two_arm())
    with pytest.raises(ValueError, match="touch surface is 7 long but the task's arc_length is 6"):
        task.sample(body, 3, rng)

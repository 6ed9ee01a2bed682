"""Sensor density of the two-arm body (issue 14, requirement 6): ``sensors_per_side``.

Doubling it to 16 gives 112 sensors at half the spacing and the same radius (the
decision in docs/decisions.md, "Touch sensors"); the per-cell masks then take two uint64
words, and the self-touch planner's fields cover sensors beyond index 63.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from callosum.framework.drive.scoring import score
from callosum.framework.plan.cmaps import config_space_map
from callosum.framework.plugins import registry
from callosum.plugins.tasks.self_touching import SelfTouching, SelfTouchingConfig
from callosum.plugins.two_arm_planar import touch as T
from callosum.plugins.two_arm_planar.body import TwoArmPlanar, TwoArmPlanarConfig
from callosum.plugins.two_arm_planar.planners.touch_data import touch_data
from helpers import two_arm


@pytest.fixture(scope="module")
def body112() -> TwoArmPlanar:
    return TwoArmPlanar(TwoArmPlanarConfig(sensors_per_side=16))


def test_112_sensors_sit_at_half_the_spacing(body112):
    arcs = body112.sensor_arcs()
    assert body112.n_sensors == len(arcs) == 112
    side, k = np.divmod(np.arange(112), 16)
    np.testing.assert_allclose(arcs, side + (k + 0.5) / 16)
    np.testing.assert_allclose(np.diff(arcs), 1 / 16)  # evenly spaced across side boundaries too
    np.testing.assert_allclose(arcs[[0, 15, 16, 111]], [1 / 32, 1 - 1 / 32, 1 + 1 / 32, 7 - 1 / 32])
    # every second one of the 112 sits halfway between two neighbours of the 56
    np.testing.assert_allclose((arcs[1::2][:-1] + arcs[2::2]) / 2, T.sensor_arcs()[:-1] + 1 / 16)
    assert T.nearest_sensor(arcs, 16).tolist() == list(range(112))
    assert [T.nearest_sensor_index(s, 16) for s in (0.0, 3.03, 6.99, 7.0)] == [0, 48, 111, 111]
    table = T.sensor_table(body112.forward(np.array([90, 180, 90, 180.0])), 16)
    assert (table["segment"] == "CD").sum() == 16 and (table["side"] == "outer").sum() == 32
    np.testing.assert_allclose(table["centre"][48], [1 / 32, 0], atol=1e-12)  # first CD sensor
    np.testing.assert_allclose(table["centre"][100], [1, 2 - 4.5 / 16], atol=1e-12)  # outer EF, F → E


@pytest.mark.parametrize("sensor", [5, 63, 64, 70, 100, 111])
def test_two_word_masks_agree_with_the_vectorised_test(body112, sensor):
    cmap = config_space_map(body112, 16)
    bits = body112.touch_bits(cmap.labels)
    assert bits.shape == (16**4, 2) and bits.dtype == np.uint64
    idx = np.stack(np.meshgrid(*[np.arange(16)] * 4, indexing="ij"), -1).reshape(-1, 4)
    q = cmap.centre(idx)
    s = np.full(len(q), body112.sensor_arcs()[sensor])
    expected = (body112.touching_tip(q, s, body112.config.sensor_radius) >= 0) & (cmap.labels.ravel() != 2)
    assert expected.any()
    np.testing.assert_array_equal(T.sensor_mask(bits, sensor), expected)
    word, bit = divmod(sensor, 64)
    np.testing.assert_array_equal((bits[:, word] >> np.uint64(bit)) & np.uint64(1), expected.astype(np.uint64))
    assert (bits[:, 1] >> np.uint64(112 - 64)).max() == 0  # no bits past sensor 111


def test_default_body_keeps_one_word_and_its_config():
    cfg = TwoArmPlanarConfig()
    assert "sensors_per_side" not in cfg.model_dump() and "sensors_per_side" not in cfg.model_dump(mode="json")
    assert TwoArmPlanarConfig(**cfg.model_dump()) == cfg
    dense = TwoArmPlanarConfig(sensors_per_side=16)
    assert dense.model_dump()["sensors_per_side"] == 16 and TwoArmPlanarConfig(**dense.model_dump()) == dense
    assert TwoArmPlanar(dense).params_hash() != TwoArmPlanar(cfg).params_hash()
    body = TwoArmPlanar(cfg)
    assert body.n_sensors == 56
    assert body.touch_bits(config_space_map(body, 6).labels).shape == (6**4, 1)


@pytest.mark.parametrize("bad", [0, -8, 65, 10**6, 2.5, "many"])
def test_bad_sensor_density_is_a_validation_error_naming_the_field(bad):
    with pytest.raises(ValidationError, match="sensors_per_side"):
        TwoArmPlanarConfig(sensors_per_side=bad)
    with pytest.raises(ValidationError, match="sensors_per_side"):
        registry().get("body", "two-arm-planar").build({"sensors_per_side": bad})


def test_reached_radius_is_the_sensor_radius_whatever_the_density(body, body112):
    """Density moves the sensors, not the task: ``reached`` (radius r, strict r/2)
    gives the same answers on the 56- and the 112-sensor body."""
    rng = np.random.default_rng(4)
    task = SelfTouching(SelfTouchingConfig(), two_arm())
    problems = task.sample(body, 400, rng)
    data = touch_data(body, 12)  # touching postures to test, from the touch grid
    q = data.cmap.centre(np.stack(np.unravel_index(np.flatnonzero((data.bits != 0).any(1)), (12,) * 4), -1))
    q = q[rng.integers(0, len(q), 400)][:, None]
    for strict in (False, True):
        a = task.reached(body, q, problems, strict=strict)
        np.testing.assert_array_equal(a, task.reached(body112, q, problems, strict=strict))
    assert task.reached(body, q, problems).any()


def test_nf1_plans_to_sensors_in_the_second_word_and_reaches_them(body112):
    reg = registry()
    task = reg.get("task", "self-touching").build(None, two_arm())
    planner = reg.get("planner", "nf1").build({"resolution": 16})
    arcs = body112.sensor_arcs()
    for sensor in (64, 100, 111):
        problems = task.sample(body112, 20, np.random.default_rng(sensor))
        problems["target_pos"] = np.full(20, arcs[sensor])
        traj = planner.plan(body112, task, problems)
        outcome = score(body112, task, problems, traj).outcome
        assert (outcome == "reached").mean() >= 0.9, (sensor, outcome)
    data = touch_data(body112, 16)
    assert data.fields.shape[0] == 112 and data.bits.shape[1] == 2
    assert ((data.fields == 0).sum(1) > 0).all()  # every one of the 112 has touching cells


def test_straight_line_goals_touch_the_denser_sensors(body112):
    reg = registry()
    task = reg.get("task", "self-touching").build(None, two_arm())
    problems = task.sample(body112, 30, np.random.default_rng(2))
    problems["target_pos"] = np.full(30, body112.sensor_arcs()[100])
    traj = reg.get("planner", "straight-line").build({"resolution": 16}).plan(body112, task, problems)
    last = traj.postures[np.arange(30), traj.lengths - 1]
    assert task.reached(body112, last[:, None], problems)[:, 0].mean() >= 0.9


def test_visual_to_touch_asks_for_the_bodys_density(body112):
    task = registry().get("task", "visual-to-touch").build(None, two_arm())
    with pytest.raises(ValueError, match="16 sensors per side but the task's per_side is 8"):
        task.sample(body112, 4, np.random.default_rng(0))
    dense = registry().get("task", "visual-to-touch").build({"per_side": 16}, two_arm())
    assert np.isfinite(dense.sample(body112, 4, np.random.default_rng(0))["target_pos"]).all()


def test_contract_check_passes_at_112_sensors():
    from callosum.framework.testing import check_component

    check_component("body", "two-arm-planar", {"sensors_per_side": 16})

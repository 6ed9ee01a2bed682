"""The body contract check (``check_component("body", …)``): the two-arm body passes, and
each deliberately broken member gets one line that says what is wrong."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from callosum.api import Component, ComponentConfig, ContractError, Effector, check_component
from callosum.plugins.two_arm_planar.body import TwoArmPlanar, TwoArmPlanarConfig

LIMITS = (20.0, 180.0)
LEFT, RIGHT = Effector("left", (0, 1), 0, LIMITS), Effector("right", (2, 3), 5, LIMITS)


def _component(cls: type, config: type[ComponentConfig] = TwoArmPlanarConfig) -> Component:
    return Component("broken", cls, config, "A deliberately broken body.")


def _with_effectors(effectors: Any) -> type:
    class WrongEffectors(TwoArmPlanar):
        def __init__(self, config: TwoArmPlanarConfig) -> None:
            super().__init__(config)
            self.effectors = effectors

    return WrongEffectors


def _fails(cls: type, message: str, config: type[ComponentConfig] = TwoArmPlanarConfig) -> str:
    with pytest.raises(ContractError, match=message) as caught:
        check_component("body", _component(cls, config))
    text = str(caught.value)
    assert text.startswith("body 'broken': ") and "\n" not in text, text  # one line naming the body
    return text


def test_the_two_arm_body_passes():
    assert check_component("body", _component(TwoArmPlanar)).n_joints == 4


# effectors

EFFECTORS = [
    ((), r"effectors must be a non-empty sequence of callosum\.api\.Effector, got \(\)"),
    (
        {"left": (0, 1), "right": (2, 3)},
        r"effectors must be a non-empty sequence",
    ),  # the old side_joints  # a dict of joints, the old side_joints
    ((("left", (0, 1), 0, LIMITS), RIGHT), r"effectors\[0\] must be a callosum\.api\.Effector"),
    ((LEFT, Effector("left", (2, 3), 5, LIMITS)), r"effector names must be unique, got \['left', 'left'\]"),
    ((LEFT, Effector("all", (2, 3), 5, LIMITS)), r"no effector may be named 'all'"),
    ((LEFT, Effector("", (2, 3), 5, LIMITS)), r"effector names must be non-empty strs"),
    ((LEFT, Effector("right", (1, 2, 3), 5, LIMITS)), r"effectors 'left' and 'right' share joint 1"),
    ((LEFT, Effector("right", (3, 4), 5, LIMITS)), r"effector 'right': joints \(3, 4\) must be .* range\(4\)"),
    ((LEFT, Effector("right", (), 5, LIMITS)), r"effector 'right': joints \(\) must be a non-empty tuple"),
    ((LEFT, Effector("right", (2, 3), 6, LIMITS)), r"effector 'right': tip 6 must index the 6 points of forward\(\)"),
    (
        (LEFT, Effector("right", (2, 3), 5, (10.0, 180.0))),
        r"effector 'right': limits \(10\.0, 180\.0\) must be \(lo, hi\) with lo < hi inside joint_limits",
    ),
    ((LEFT, Effector("right", (2, 3), 5, (90.0, 90.0))), r"effector 'right': limits \(90\.0, 90\.0\) must be"),
]


@pytest.mark.parametrize("effectors, message", EFFECTORS, ids=[m[:40] for _, m in EFFECTORS])
def test_broken_effectors_are_named(effectors, message):
    _fails(_with_effectors(effectors), message)


def test_an_effector_need_not_cover_every_joint_and_may_have_narrower_limits():
    body = _with_effectors((LEFT, Effector("right", (2, 3), 5, (30.0, 170.0))))
    check_component("body", _component(body))


# hand_ik


class ValidityPerPosture(TwoArmPlanar):
    def hand_ik(self, tips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q, valid = super().hand_ik(tips)
        return q, np.asarray(valid.all(axis=1))


class NothingInReach(TwoArmPlanar):
    def hand_ik(self, tips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q, valid = super().hand_ik(tips)
        return q, np.zeros_like(valid)


class OffByADegree(TwoArmPlanar):
    def hand_ik(self, tips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q, valid = super().hand_ik(tips)
        return q + 1.0, valid


class FloatValidity(TwoArmPlanar):
    def hand_ik(self, tips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q, valid = super().hand_ik(tips)
        return q, valid.astype(float)


@pytest.mark.parametrize(
    "body, message",
    [
        (ValidityPerPosture, r"hand_ik validity must have shape \(4, 2\), got \(4,\)"),
        (NothingInReach, r"hand_ik calls effector 'left''s tips of safe postures invalid"),
        (FloatValidity, r"hand_ik validity must be bools, got float64"),
        (OffByADegree, r"hand_ik's postures put effector 'left''s tip \(point 0 of forward\) 0\.0\d+ off its target"),
    ],
)
def test_a_broken_hand_ik_is_named(body, message):
    _fails(body, message)


# the certified continuous check against dense sampling


class WaypointsOnly(TwoArmPlanar):
    """Checks each path's postures, not the steps between them (sampling, not certified)."""

    def polyline_check(self, traj: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, width = traj.shape[:2]
        valid = np.arange(width)[None, :] < np.asarray(lengths)[:, None]
        c = np.full((n, width), np.inf)
        c[valid] = self.clearance(traj[valid])
        touching = c <= 1e-12
        first = np.where(touching.any(axis=1), touching.argmax(axis=1), -1)
        return c.min(axis=1), first, (c < self.thickness).any(axis=1) | (first >= 0)

    def segment_clear(self, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:  # the certified one
        return TwoArmPlanar.polyline_check(self, np.stack([qa, qb], axis=1), np.full(len(qa), 2))[1] < 0


class OneStepLate(TwoArmPlanar):
    """Reports contact one posture after the step that reaches it."""

    def polyline_check(self, traj: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c, first, thick = super().polyline_check(traj, lengths)
        return c, np.where(first > 0, np.minimum(first + 1, np.asarray(lengths) - 1), first), thick


class NeverThick(TwoArmPlanar):
    def polyline_check(self, traj: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c, first, thick = super().polyline_check(traj, lengths)
        return c, first, np.zeros_like(thick)


class InfiniteClearance(TwoArmPlanar):
    def polyline_check(self, traj: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c, first, thick = super().polyline_check(traj, lengths)
        return np.full_like(c, np.inf), first, thick


class IgnoresLengths(TwoArmPlanar):
    """Checks every posture of a padded path up to the last finite one, not ``lengths``."""

    def polyline_check(self, traj: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return super().polyline_check(traj, np.full(len(traj), 2))


class SegmentsAlwaysClear(TwoArmPlanar):
    def segment_clear(self, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
        return np.ones(len(np.atleast_2d(qa)), dtype=bool)


@pytest.mark.parametrize(
    "body, message",
    [
        (
            WaypointsOnly,
            r"polyline_check misses contact: dense samples touch at s=0\.\d+ of path \d+ from \[.*\] to \[.*\]",
        ),
        (OneStepLate, r"polyline_check reports contact late: at waypoint \d \(the step from s=.*\), but dense samples"),
        (NeverThick, r"polyline_check reports no thick contact, but dense samples come within thickness"),
        (InfiniteClearance, r"polyline_check's smallest clearance inf of path \d+ .* must lie in 0…"),
        (IgnoresLengths, r"polyline_check( misses contact|'s smallest clearance .* must lie in 0…)"),
        (SegmentsAlwaysClear, r"segment_clear calls path \d+ from .* clear, but dense samples touch at s="),
    ],
)
def test_a_continuous_check_that_dense_sampling_contradicts_is_named(body, message):
    _fails(body, message)


def test_the_continuous_check_is_cheap():
    import time

    check_component("body", _component(TwoArmPlanar))  # numba's compiled kernels are loaded after this
    start = time.perf_counter()
    check_component("body", _component(TwoArmPlanar))
    assert time.perf_counter() - start < 1.0


# step


class Stepping(TwoArmPlanar):
    """A DynamicBody: the kinematic step, each joint's move halved."""

    def step(self, q: np.ndarray, out: np.ndarray, eta: float) -> np.ndarray:
        return q + 0.5 * np.clip(out, -eta, eta)


class Drifting(Stepping):
    def step(self, q: np.ndarray, out: np.ndarray, eta: float) -> np.ndarray:
        return super().step(q, out, eta) + 0.1


class OneRowStep(Stepping):
    def step(self, q: np.ndarray, out: np.ndarray, eta: float) -> np.ndarray:
        return super().step(q, out, eta)[0]


class NotAMethod(TwoArmPlanar):
    step = 1.0


def test_a_dynamic_body_passes():
    check_component("body", _component(Stepping))


@pytest.mark.parametrize(
    "body, message",
    [
        (Drifting, r"step\(q, zeros, eta\) moves the posture: zero output must hold it"),
        (OneRowStep, r"step\(q \(4, n_joints\), out, eta\) must have shape \(4, 4\), got \(4,\)"),
        (NotAMethod, r"step must be a method step\(q, out, eta\), got 1\.0"),
    ],
)
def test_a_broken_step_is_named(body, message):
    _fails(body, message)


# touch_bits


class Untouchable(TwoArmPlanar):
    def touch_bits(self, labels: np.ndarray) -> np.ndarray:
        return np.zeros((labels.size, 0), dtype=np.uint64)


class SignedBits(TwoArmPlanar):
    def touch_bits(self, labels: np.ndarray) -> np.ndarray:
        return super().touch_bits(labels).astype(np.int64)


def test_a_body_without_touch_sensors_gives_zero_words():
    check_component("body", _component(Untouchable))


def test_touch_bits_of_the_wrong_type_are_named():
    _fails(SignedBits, r"touch_bits\(labels\) must be \(cells, words\) uint64 with cells = 256 .*got \(256, 1\) int64")


# params_hash


class ConstantHash(TwoArmPlanar):
    def params_hash(self) -> str:
        return "0" * 16


class RandomHash(TwoArmPlanar):
    def params_hash(self) -> str:
        return np.random.default_rng().bytes(8).hex()


class EmptyHash(TwoArmPlanar):
    def params_hash(self) -> str:
        return ""


class Unconfigurable(ConstantHash):
    """Its config has no fields: no other config to hash apart."""

    def __init__(self, config: ComponentConfig) -> None:
        super().__init__(TwoArmPlanarConfig())  # its own config: no other is built from ComponentConfig


def test_a_hash_that_ignores_the_config_is_named():
    _fails(
        ConstantHash, r"params_hash\(\) is the same with thickness=0\.18\d* as with thickness=0\.166\d*: it must change"
    )


def test_a_hash_that_changes_between_builds_is_named():
    _fails(RandomHash, r"params_hash\(\) differs between two builds of one config")


def test_an_empty_hash_is_named():
    _fails(EmptyHash, r"params_hash\(\) must give a non-empty str, got ''")


def test_a_config_without_a_field_to_change_needs_no_second_hash():
    check_component("body", _component(Unconfigurable, ComponentConfig))


def test_the_hash_check_changes_another_numeric_field_without_thickness():
    class NoThicknessConfig(ComponentConfig):
        reach: float = 1.0

    class Reach(ConstantHash):
        def __init__(self, config: NoThicknessConfig) -> None:
            super().__init__(TwoArmPlanarConfig(segment_length=config.reach))
            self.config = config  # type: ignore[assignment]  # the config it was built from

    _fails(Reach, r"params_hash\(\) is the same with reach=1\.1 as with reach=1\.0", NoThicknessConfig)

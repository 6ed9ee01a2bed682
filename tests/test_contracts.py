"""Typed contracts and the plugin authors' checker: every built-in passes it, every hook
kind has a built-in, and broken components get a message that names what is wrong."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from callosum.framework.components import KINDS, Component, ComponentConfig
from callosum.framework.contracts import CONTRACTS, Body, Task, members, missing
from callosum.framework.plugins import registry
from callosum.framework.testing import ContractError, check_component
from callosum.plugins.two_arm_planar.planners.straight_line import StraightLineConfig, StraightLinePlanner
from callosum.plugins.tasks.posture_to_posture import PostureToPosture, PostureToPostureConfig
from callosum.plugins.two_arm_planar.body import TwoArmPlanar, TwoArmPlanarConfig

# Probes whose default config fits no run: the checker needs a config that says what to do.
PARAMS = {("probe", "lesion"): {"blocks": ["h1->out"]}}
BUILTINS = sorted(
    (e.kind, name) for (_, name), e in registry().entries.items() if e.provider.startswith("callosum.plugins.")
)


# Kinds no built-in provides, and the test module where the checker is tested on one of its own.
PLUGIN_ONLY = {"trainer": "test_trainers.py"}


@pytest.mark.parametrize("kind", KINDS)
def test_every_hook_kind_has_a_builtin_implementation(kind):
    if kind in PLUGIN_ONLY:  # the checker's tests of it are there instead
        assert 'check_component("trainer"' in (Path(__file__).parent / PLUGIN_ONLY[kind]).read_text()
        return
    assert any(k == kind for k, _ in BUILTINS), f"no built-in {kind}: the checker's tests cannot cover that kind"


@pytest.mark.parametrize("kind, name", BUILTINS, ids=[f"{k}:{n}" for k, n in BUILTINS])
def test_builtin_passes_its_contract(kind, name):
    built = check_component(kind, name, PARAMS.get((kind, name)))
    assert isinstance(built, CONTRACTS[kind])


@pytest.mark.parametrize("planner", ["nf1", "nf1-one-arm", "nf1-clear", "straight-line"])
def test_planners_pass_on_touch_targets(planner):
    check_component("planner", planner, task="self-touching")


def test_fixture_comes_with_the_installed_package(callosum_checker):
    assert callosum_checker("task", "posture-to-posture").n_inputs == 8


def test_members_cover_what_the_framework_calls():
    """The members the issue found missing from the prose are declared."""
    assert {"in_bounds", "thickness", "n_joints", "hand_ik", "polyline_check"} <= set(members(Body))
    assert {"reached", "encode", "withheld", "load_problems", "problem_keys"} <= set(members(Task))


class Lacking:
    """A body with joints but no geometry."""

    n_joints = 4

    def __init__(self, config: ComponentConfig) -> None:
        self.config = config


class NoLimits(TwoArmPlanar):
    def in_bounds(self, q: np.ndarray) -> np.ndarray:
        return np.ones(np.shape(q)[:-1], dtype=bool)


class BlindTask(PostureToPosture):
    """Its input never shows the goal."""

    def encode(self, body: Any, q: np.ndarray, problems: Any) -> np.ndarray:
        return np.concatenate([q, np.zeros_like(q)], axis=-1) / 100.0


class WrongShapeTask(PostureToPosture):
    def reached(self, body: Any, q: np.ndarray, problems: Any, strict: bool = False) -> np.ndarray:
        return super().reached(body, q, problems, strict)[:, 0]


class LateStart(StraightLinePlanner):
    def plan(self, body: Any, task: Any, problems: Any, progress: Callable[[int], None] | None = None) -> Any:
        traj = super().plan(body, task, problems, progress)
        traj.postures[:, 0] += 1.0
        return traj


class PlainModule:
    def build(self, n_inputs: int, n_outputs: int, task: Any, output_scale: float) -> torch.nn.Module:
        return torch.nn.Linear(n_inputs, n_outputs)


class Unguarded:
    """Lets an item's exception escape instead of yielding it."""

    def map(self, fn: Callable[[Any], Any], items: Any) -> Any:
        for item in items:
            yield item, fn(item)


def _fake(factory: Callable[[Any], Any], config: type[ComponentConfig] = ComponentConfig) -> Component:
    return Component("broken", factory, config, "A deliberately broken component.")


BROKEN = [
    (
        "body",
        _fake(Lacking),
        r"body 'broken': lacks length, thickness, .*in_bounds.* \(callosum\.api\.Body\)",
    ),
    ("body", _fake(NoLimits, TwoArmPlanarConfig), "in_bounds is True for a posture outside the joint limits"),
    ("task", _fake(BlindTask, PostureToPostureConfig), "withheld problems encode like the shown ones"),
    (
        "task",
        _fake(WrongShapeTask, PostureToPostureConfig),
        r"reached\(.*strict=False\) must have shape \(6, 2\), got \(6,\)",
    ),
    ("planner", _fake(LateStart, StraightLineConfig), "trajectories must begin at the start postures"),
    (
        "architecture",
        _fake(lambda cfg: PlainModule()),
        "must return a callosum.api.Network subclass",
    ),
    ("executor", _fake(lambda cfg: Unguarded()), r"map\(fn, items\) raised ValueError: math domain error"),
]


BROKEN_IDS = [
    f"{kind}:{component.factory.__name__}-{i}" for i, (kind, component, _) in enumerate(BROKEN)
]  # no addresses: every xdist worker collects the same ids


@pytest.mark.parametrize("kind, component, message", BROKEN, ids=BROKEN_IDS)
def test_broken_component_gets_a_clear_message(kind, component, message):
    with pytest.raises(ContractError, match=message) as caught:
        check_component(kind, component)
    assert isinstance(caught.value, AssertionError)  # pytest shows it as a plain test failure


def test_missing_lists_only_absent_members():
    assert missing(TwoArmPlanar(TwoArmPlanarConfig()), Body) == []
    assert missing(Lacking(ComponentConfig()), Body) == [m for m in members(Body) if m not in ("config", "n_joints")]
    assert missing(object(), Task) == members(Task)

"""Trainers (issue 35): a training method a plugin provides and a study selects instead of
imitating a planner. The contract checker on a small trainer and on broken ones; the run
model (no ``training`` table, the planner optional, keys of runs without a trainer
unchanged); and a study that trains with one, planner-less, end to end.

No built-in component is a trainer (MotorNet's, ``motornet-backprop``, is in
``examples/callosum-motornet``), so the checker's coverage of the kind is here, on
``Nudge``: a few SGD steps of a network's first output toward each problem's goal."""

from __future__ import annotations

import textwrap
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import pytest
import torch
from pydantic import Field

from callosum.api import Component, ComponentConfig, Network, Trainer, TrainingMetric, check_component, is_stateful
from callosum.framework.plugins import Registry, registry
from callosum.framework.study import RunSpec, StudyError, parse_study
from callosum.framework.testing import ContractError

pytestmark = pytest.mark.usefixtures("one_torch_thread")


class NudgeConfig(ComponentConfig):
    updates: int = Field(3, ge=1)
    lr: float = Field(0.05, gt=0)


class Nudge:
    """Each update: 16 problems drawn from ``seed``, the network's output at their start
    moved toward (goal − start) / 100 by one SGD step on the squared error."""

    def __init__(self, config: NudgeConfig) -> None:
        self.config = config

    def unfit(self, shape: Any) -> str | None:
        return "it needs a kinematic body" if shape.body is not None and is_stateful(shape.body) else None

    def generator(self, seed: int) -> np.random.Generator:
        return np.random.default_rng(seed)

    def train(self, network: Network, body: Any, task: Any, seed: int) -> Sequence[TrainingMetric]:
        rng = self.generator(seed)
        optimizer = torch.optim.SGD(network.parameters(), lr=self.config.lr)
        metrics: list[TrainingMetric] = []
        for k in range(self.config.updates):
            p = task.sample(body, 16, rng)
            x = torch.from_numpy(task.encode(body, p["start"], p).astype(np.float32))
            goal = (task.goal_postures(body, p) - p["start"]) / 100.0
            loss = (network(x) - torch.from_numpy(goal.astype(np.float32))).square().mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            metrics.append(("train_loss", k, float(loss.detach())))
        return metrics


class Silent(Nudge):
    def train(self, network: Network, body: Any, task: Any, seed: int) -> Sequence[TrainingMetric]:
        super().train(network, body, task, seed)
        return []


class Idle(Nudge):
    def train(self, network: Network, body: Any, task: Any, seed: int) -> Sequence[TrainingMetric]:
        return [("train_loss", 0, 1.0)]


class Unseeded(Nudge):
    def generator(self, seed: int) -> np.random.Generator:
        return np.random.default_rng()  # fresh entropy: not from seed


class Picky(Nudge):
    def unfit(self, shape: Any) -> str | None:
        return "it trains nothing here"


def nudge(factory: type = Nudge, name: str = "nudge") -> Component:
    return Component(name, factory, NudgeConfig, "a few SGD steps toward the goal")


def test_a_working_trainer_passes_the_checker() -> None:
    built = check_component("trainer", nudge(), task="posture-to-posture", architecture="feedforward")
    assert isinstance(built, Trainer)
    check_component("trainer", nudge(), {"updates": 2}, task="visual-target")  # the recurrent net


@pytest.mark.parametrize(
    "factory, message",
    [
        (Silent, "train returned no metrics"),
        (Idle, "train left every weight as it was"),
        (Unseeded, "it must draw everything from seed"),
        (Picky, "cannot train architecture 'recurrent'"),
    ],
)
def test_a_broken_trainer_gets_a_clear_message(factory: type, message: str) -> None:
    with pytest.raises(ContractError, match=message):
        check_component("trainer", nudge(factory), task="visual-target")


@pytest.fixture
def reg() -> Iterator[Registry]:
    """The installed components plus trainers ``nudge`` and ``picky`` (in the process-wide
    registry, for the runner; taken out after)."""
    shared = registry()
    shared.add("trainer", nudge(), "tests")
    shared.add("trainer", nudge(Picky, "picky"), "tests")
    yield shared
    for name in ("nudge", "picky"):
        del shared.entries[("trainer", name)]


STUDY = """
name = "trained"
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
architecture = { name = "feedforward", hidden = [8, 8] }
evaluation = { n = 40, record = 0 }
"""


def runs(text: str, reg: Registry) -> list[RunSpec]:
    return parse_study(textwrap.dedent(STUDY) + textwrap.dedent(text), "s.toml", reg).runs


def errors(text: str, reg: Registry) -> list[str]:
    with pytest.raises(StudyError) as info:
        runs(text, reg)
    return info.value.messages


def test_a_trainer_run_needs_no_planner_and_has_no_training(reg: Registry) -> None:
    (spec,) = runs('[[runs]]\ntrainer = { name = "nudge", updates = 2 }', reg)
    assert spec.planner is None and spec.training is None and spec.rollout is not None
    resolved = spec.resolved()
    assert resolved["trainer"] == {"name": "nudge", "updates": 2, "lr": 0.05} and "training" not in resolved
    assert "trainer" in spec.code  # its code is part of the key: an edited trainer trains anew
    assert RunSpec.from_resolved(resolved, code=spec.code).key == spec.key


def test_a_run_without_a_trainer_keeps_its_key(reg: Registry) -> None:
    """The field is omitted when unset: a finished imitation run's key is what it was."""
    (spec,) = runs('[[runs]]\nplanner = { name = "straight-line" }', reg)
    assert "trainer" not in spec.resolved() and "trainer" not in spec.code
    assert spec.training is not None  # imitation, the default
    assert RunSpec.model_validate({**spec.model_dump(), "trainer": None}).key == spec.key


def test_a_trainer_run_may_name_a_planner_to_score_by(reg: Registry) -> None:
    (spec,) = runs('[[runs]]\ntrainer = { name = "nudge" }\nplanner = { name = "straight-line" }', reg)
    assert spec.planner is not None and spec.training is None


@pytest.mark.parametrize(
    "text, message",
    [
        ('trainer = { name = "nudge" }\ntraining = { epochs = 2 }', "'training' configures imitation of the planner"),
        ('trainer = { name = "picky" }', "trainer 'picky' cannot train this run: it trains nothing here"),
        ('trainer = { name = "nope" }', "unknown trainer 'nope'"),
        ("", "needs a 'planner' to generate its teacher data (or a 'trainer')"),
    ],
)
def test_trainer_errors(reg: Registry, text: str, message: str) -> None:
    assert any(message in m for m in errors(f"[[runs]]\n{text}", reg))


def test_a_trainer_needs_an_architecture(reg: Registry) -> None:
    (spec,) = runs('[[runs]]\ntrainer = { name = "nudge" }', reg)
    with pytest.raises(ValueError, match="'trainer' needs an 'architecture'"):
        RunSpec.model_validate({**spec.model_dump(), "architecture": None, "rollout": None})


def test_a_study_trains_with_its_trainer_and_scores_without_a_planner(reg: Registry, run_study: Any) -> None:
    from callosum.framework.store import db, reading

    url = run_study("trained", textwrap.dedent(STUDY) + '[[runs]]\nlabel = "nudged"\ntrainer = { name = "nudge" }\n')
    engine = db.connect(url)
    try:
        (key,) = reading.finished_keys(engine, "trained")
        metrics = reading.finished_metrics(engine, "trained", key) or []
    finally:
        engine.dispose()
    names = [name for name, _, _ in metrics]
    assert {"train_loss", "train_seconds", "reached"} <= set(names)
    assert "path_ratio" not in names  # no planner: no reference path to compare with
    assert names.count("train_loss") == NudgeConfig().updates

"""Training in phases: phase 0 on the teacher data, then one phase per relabelling round
on the network's own rollouts (``training.relabel``, ``sequence.relabel``), each phase's
result kept until the end so an interrupted training resumes phase by phase; with
``training.select`` every epoch is scored by closed-loop rollouts and the best phase's
network is kept.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np
import torch

from callosum.framework.configs import RelabelConfig, RolloutConfig, SelectConfig, TrainingConfig
from callosum.framework.contracts import as_problems
from callosum.framework.drive.rollout import drive
from callosum.framework.drive.scoring import score
from callosum.framework.learn.checkpoints import load_checkpoint, save_checkpoint
from callosum.framework.learn.datasets import TeacherDataset
from callosum.framework.learn.loop import Objective, TrainResult, fit
from callosum.framework.learn.networks import Network
from callosum.framework.learn.relabel import Relabelled, own_rollout_sequences

if TYPE_CHECKING:
    from callosum.framework.contracts import Planner


@dataclass(frozen=True)
class Relabelling:
    """The relabelling rounds of a training (``config``; None: none) and what each needs
    besides the network: the teacher set, the planner that continues each branch, the
    rollout rule, the training trajectories to roll out, and the run's seed; ``field``
    names the config option in errors. ``val_ids``: the validation trajectories, whose
    tasks ``training.select`` rolls out."""

    config: RelabelConfig | None
    dataset: TeacherDataset
    planner: Planner | None
    rollout: RolloutConfig | None
    teacher_ids: np.ndarray
    seed: int
    settle: int
    field: str
    val_ids: np.ndarray


def rollout_reached(model: Network, source: Relabelling, select: SelectConfig) -> Callable[[], float]:
    """The fraction of (up to ``select.problems``) validation tasks the network reaches
    closed-loop, under the run's rollout rule (``select.strict``: the strict reading)."""
    if source.rollout is None:
        raise ValueError("training.select needs the run's rollout config")
    rollout, data = source.rollout, source.dataset
    ids = source.val_ids[: select.problems]
    problems = as_problems({k: v[ids] for k, v in data.problems.items()})

    def reached() -> float:
        traj, _ = drive(model, data.body, data.task, problems, rollout, settle=source.settle, strict=select.strict)
        return float(np.mean(score(data.body, data.task, problems, traj, select.strict).outcome == "reached"))

    return reached


def phased_training(
    model: Network,
    objective: Callable[[], Objective],
    grow: Callable[[Relabelled], int],
    cfg: TrainingConfig,
    source: Relabelling,
    checkpoint: Path,
    generator: torch.Generator,
    on_epoch: Callable[[int, float], bool] | None,
) -> TrainResult:
    """Phase 0 on the teacher data, then one phase per relabelling round: the network is
    rolled out on training tasks and the planner's continuations are added (``grow``
    adds them to the training data and returns how many sequences it took; ``objective``
    is the training over the data as it stands). Each phase's result is kept beside
    ``checkpoint`` until the end, so an interrupted training resumes phase by phase;
    ``on_epoch`` (see :func:`fit`) is told after every epoch of every phase. With
    ``training.select`` every epoch is scored by rollouts and the best phase's network is
    kept at the end (phases compare: the same validation tasks score them all)."""
    if cfg.select is not None:
        reached = rollout_reached(model, source, cfg.select)
        unselected = objective
        objective = lambda: dataclasses.replace(unselected(), reached=reached)  # noqa: E731
    phases = [train_phase(model, objective(), cfg, checkpoint, 0, generator, on_epoch)]
    relabel = source.config
    for number in range(1, 1 + (relabel.rounds if relabel else 0)):
        if relabel is None or source.planner is None or source.rollout is None:
            raise ValueError(f"{source.field} needs the run's planner and rollout config")
        new = own_rollout_sequences(
            model,
            source.dataset.body,
            source.dataset.task,
            source.dataset.problems,
            source.planner,
            source.rollout,
            relabel,
            settle=source.settle,
            target=cfg.target,
            teacher_ids=source.teacher_ids,
            rng=np.random.default_rng([source.seed, 10**6 + number]),
        )
        added = 0 if new is None else grow(new)
        phase_cfg = cfg.model_copy(update={"epochs": relabel.epochs, "patience": relabel.epochs, "lr": relabel.lr})
        phases.append(train_phase(model, objective(), phase_cfg, checkpoint, number, generator, on_epoch))
        phases[-1].relabelled.append(added)
    if cfg.select is not None:
        kept = min(range(len(phases)), key=lambda i: phases[i].best)  # the earliest of equals
        saved = load_checkpoint(phase_file(checkpoint, kept))
        assert saved is not None  # every phase's file stays until the end
        model.load_state_dict(saved["model"])
    for number in range(len(phases)):
        phase_file(checkpoint, number).unlink(missing_ok=True)
    return merge_phases(phases)


def phase_file(checkpoint: Path, number: int) -> Path:
    return checkpoint.with_name(f"{checkpoint.stem}.phase{number}{checkpoint.suffix}")


def train_phase(
    model: Network,
    objective: Objective,
    cfg: TrainingConfig,
    checkpoint: Path,
    number: int,
    generator: torch.Generator,
    on_epoch: Callable[[int, float], bool] | None,
) -> TrainResult:
    """One training phase, or its stored result when an earlier attempt finished it."""
    done = phase_file(checkpoint, number)
    saved = load_checkpoint(done)
    if saved is not None and "result" in saved:  # (a phase file of an older version: trained again)
        model.load_state_dict(saved["model"])
        generator.set_state(saved["generator"])
        return TrainResult(**saved["result"])
    working = checkpoint if number == 0 else checkpoint.with_name(f"{checkpoint.stem}.{number}{checkpoint.suffix}")
    result = fit(model, objective, cfg, working, generator, on_epoch)
    save_checkpoint(
        done, {"model": model.state_dict(), "generator": generator.get_state(), "result": dataclasses.asdict(result)}
    )
    return result


def merge_phases(phases: list[TrainResult]) -> TrainResult:
    """One result for all phases: curves and relabelling rounds in order, times, epochs
    and samples seen summed."""
    return TrainResult(
        [v for p in phases for v in p.train_loss],
        [v for p in phases for v in p.val_loss],
        sum((p.seconds for p in phases), 0.0),
        sum(p.epochs for p in phases),
        phases[-1].samples,
        sum((float(p.epochs) * p.samples for p in phases), 0.0),
        [n for p in phases for n in p.relabelled],
        [v for p in phases for v in p.val_reached],
        min(p.best for p in phases),
    )

"""A run's trained network: built from its architecture, trained on its planner's teacher
set (or by its ``trainer``, :mod:`callosum.framework.trainers`), or loaded from the cache
when an identical training ran before. Reached through
:func:`callosum.framework.drive.scored.scored_network` (the network as the run scored it),
the one home of the runner, ``callosum evaluate``, the probes and :func:`callosum.load_network`."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from callosum.framework.learn.datasets import (
    TeacherDataset,
    still_idle_demonstrations,
    strict_demonstrations,
    teacher_dataset,
)
from callosum.framework.effectors import is_stateful, n_controls
from callosum.framework.seeds import training_seed
from callosum.framework.store.cache import cached_arrays
from callosum.framework.store.metric import Metric

if TYPE_CHECKING:
    from callosum.framework.contracts import ArchitectureBuilder, Body, Planner, Task
    from callosum.framework.learn.loop import TrainResult
    from callosum.framework.learn.networks import Network
    from callosum.framework.study import RunSpec

NETWORK_FORMAT = 1  # bump when the meaning of cached network arrays changes


def trained_network(
    spec: RunSpec,
    body: Body,
    task: Task,
    run_dir: Path,
    planner: Planner | None = None,
    builder: ArchitectureBuilder | None = None,
) -> tuple[Network, list[Metric]]:
    """The run's trained network and its training metrics (``run_dir`` holds the training
    checkpoint; ``planner`` and ``builder`` the run's built planner and architecture, built
    here when not given). Weights are cached by everything but the evaluation, so runs
    that only score the same network differently (the dual task's two halves, lesions)
    train it once."""
    import torch

    model = build_network(spec, body, task, builder)

    def train() -> dict[str, np.ndarray]:
        from callosum.framework.learn.ensemble import train_pairs_ensemble
        from callosum.framework.learn.ensemble_rules import ensemble_trains
        from callosum.framework.learn.ensemble_sequences import train_sequences_ensemble
        from callosum.framework.learn.sequences import train_sequences
        from callosum.framework.learn.training import train_pairs

        if spec.trainer is not None:  # trained by a plugin's method: no teacher
            return network_arrays(model, trainer_result(spec, model, body, task))
        cfg = spec.training
        assert cfg is not None  # an imitation run: RunSpec fills its training config in
        teacher = planner if planner is not None else spec.component("planner")
        dataset = training_dataset(spec, body, task, teacher)
        checkpoint, seed = run_dir / "checkpoint.pt", training_seed(spec.seed)
        rollout = spec.rollout
        ensemble = run_dir / "ensemble.pt"
        together = ensemble_trains(spec, model)  # a row of one: the network its row's ensemble gives it
        if together and cfg.sequence is not None:
            result = train_sequences_ensemble([model], dataset, cfg, [seed], ensemble)[0]
        elif together:
            result = train_pairs_ensemble([model], dataset, cfg, [seed], ensemble, planner=teacher, rollout=rollout)[0]
        elif cfg.sequence is not None:
            result = train_sequences(model, dataset, cfg, checkpoint, seed, planner=teacher, rollout=rollout)
        else:
            result = train_pairs(model, dataset, cfg, checkpoint, seed, planner=teacher, rollout=rollout)
        return network_arrays(model, result)

    arrays = cached_arrays("network", network_meta(spec), train)
    model.load_state_dict(
        {k[len("param.") :]: torch.from_numpy(np.array(v)) for k, v in arrays.items() if k.startswith("param.")}
    )
    columns = (arrays["metric.name"].tolist(), arrays["metric.step"].tolist(), arrays["metric.value"].tolist())
    return model, [Metric(*m) for m in zip(*columns)]


@dataclass(frozen=True)
class TrainerResult:
    """A trainer's metrics, as :func:`network_arrays` reads a training's."""

    metrics: list[Metric]


def trainer_result(spec: RunSpec, model: Network, body: Body, task: Task) -> TrainerResult:
    """Train ``model`` with the run's trainer (:mod:`callosum.framework.trainers`) from the
    run's training seed; its metrics, and the wall time as ``train_seconds``."""
    t0 = time.perf_counter()
    metrics = [
        Metric(str(n), int(k), float(v))
        for n, k, v in spec.component("trainer").train(model, body, task, training_seed(spec.seed))
    ]
    if not metrics:
        raise ValueError(f"trainer {spec.trainer.name if spec.trainer else ''!r} returned no training metrics")
    return TrainerResult(metrics + [Metric("train_seconds", 0, time.perf_counter() - t0)])


def network_arrays(model: Network, result: TrainResult | TrainerResult) -> dict[str, np.ndarray]:
    """What the trained-network cache holds of a run: its weights and training metrics."""
    names, steps, values = zip(*result.metrics)
    arrays = {f"param.{k}": v.detach().cpu().numpy() for k, v in model.state_dict().items()}
    return arrays | {"metric.name": np.array(names), "metric.step": np.array(steps), "metric.value": np.array(values)}


def network_meta(spec: RunSpec) -> dict[str, Any]:
    """What a run's trained network is cached by: its resolved config but the evaluation,
    and the code that trains it (an edited component trains anew). Runs with equal metas
    share one training."""
    meta: dict[str, Any] = {
        "format": NETWORK_FORMAT,
        "run": {k: v for k, v in spec.resolved().items() if k != "evaluation"},
    }
    if spec.code:
        meta["code"] = spec.code
    return meta


def training_dataset(spec: RunSpec, body: Body, task: Task, planner: Planner) -> TeacherDataset:
    """The teacher set as the run's training sees it: its planner's trajectories, with
    the still-idle and strict teacher applied when the training asks for them."""
    assert spec.training is not None  # a network run
    dataset = teacher_dataset(body, task, planner, spec.training.trajectories, spec.training.dataset_seed)
    if spec.training.still_idle_teacher:
        dataset = still_idle_demonstrations(dataset)
    if spec.training.strict_teacher:
        dataset = strict_demonstrations(dataset)
    return dataset


def build_network(spec: RunSpec, body: Body, task: Task, builder: ArchitectureBuilder | None = None) -> Network:
    """The run's untrained network (from ``builder``, the run's built architecture, or
    one built here), initialised from the run's training seed."""
    import torch

    builder = builder if builder is not None else spec.component("architecture")
    torch.manual_seed(training_seed(spec.seed))
    # every architecture's network subclasses network.Network (the Network contract)
    return cast("Network", builder.build(task.n_inputs, n_controls(body), task, output_scale(spec, body)))


def settle_steps(spec: RunSpec) -> int:
    """Steps a recurrent network rests at the start posture before the target shows."""
    return spec.training.sequence.settle if spec.training and spec.training.sequence else 0


def output_scale(spec: RunSpec, body: Body) -> float:
    """Degrees per output unit, so that teacher outputs are O(1): the joints' half-range
    for −∇V = p − q (tens of degrees), the step length η for the next-step form; 1 for a
    stateful body, whose outputs are motor commands."""
    assert spec.rollout is not None  # a network run: RunSpec fills it in
    if is_stateful(body):
        return 1.0  # a stateful body's outputs are motor commands, not degrees
    if spec.training is None:  # trained by a trainer: outputs are steps in units of η
        return spec.rollout.eta
    lo, hi = body.joint_limits
    return (hi - lo) / 2 if spec.training.target == "gradient" else spec.rollout.eta

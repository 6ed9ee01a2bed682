"""Training a stateless network on teacher pairs (:func:`train_pairs`), shared by every
architecture that is not trained through time (:mod:`.sequences` is the other kind).

The pieces are modules of their own: the pairs and their validation split
(:mod:`.pairs`), the loss weights (:mod:`.weighting`), the shared epoch loop and its
checkpoints (:mod:`.loop`, :mod:`.checkpoints`), and the phases of a training with
relabelling rounds (:mod:`.phases`). Deterministic for a seed on a machine.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np
import torch

from callosum.framework.configs import RolloutConfig, TrainingConfig
from callosum.framework.contracts import as_problems
from callosum.framework.learn.auxiliary import auxiliary_loss, auxiliary_targets
from callosum.framework.learn.datasets import TeacherDataset
from callosum.framework.learn.loop import Objective, TrainResult
from callosum.framework.learn.networks import Network
from callosum.framework.learn.pairs import dataset_tensors, split_by_trajectory
from callosum.framework.learn.phases import Relabelling, phased_training
from callosum.framework.learn.relabel import Relabelled
from callosum.framework.learn.weighting import mean_loss, subset_weights, weighted_mse

if TYPE_CHECKING:
    from callosum.framework.contracts import Planner


def train_pairs(
    model: Network,
    dataset: TeacherDataset,
    cfg: TrainingConfig,
    checkpoint: Path,
    seed: int,
    on_epoch: Callable[[int, float], bool] | None = None,
    planner: Planner | None = None,
    rollout: RolloutConfig | None = None,
) -> TrainResult:
    """Train a stateless network on shuffled (input, teacher) pairs (see :func:`.loop.fit`),
    then, with ``training.relabel``, rounds on the network's own rollouts: the planner's
    way on from a random point of each rollout joins the pairs (its own prefix is not
    needed: a stateless network's output depends on the posture alone)."""
    pairs = dataset_tensors(dataset, cfg, float(model.output_scale), seed)
    aux = auxiliary_targets(model, dataset, cfg, seed)  # None: no auxiliary loss (framework/learn/auxiliary.py)
    generator = torch.Generator().manual_seed(seed)
    train_rows, val_rows = split_by_trajectory(dataset, cfg.validation, generator)
    traj = np.asarray(dataset.arrays["trajectory"], dtype=np.int64)
    teacher_ids, val_ids = np.unique(traj[train_rows.numpy()]), np.unique(traj[val_rows.numpy()])
    rows = torch.cat([train_rows, torch.arange(len(dataset), len(pairs.x))])  # goal samples: training only

    def objective() -> Objective:
        def epoch(optimizer: torch.optim.Optimizer, generator: torch.Generator, _: int) -> float:
            order = rows[torch.randperm(len(rows), generator=generator)]
            running = 0.0
            for lo in range(0, len(order), cfg.batch_size):
                idx = order[lo : lo + cfg.batch_size]
                loss = weighted_mse(model(pairs.x[idx]), pairs.y[idx], pairs.w[idx])
                if aux is not None:
                    loss = loss + auxiliary_loss(model, aux, pairs.x, idx)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                running += loss.item() * len(idx)
            return running / len(order)

        return Objective(epoch, lambda: mean_loss(model, pairs.x, pairs.y, pairs.w, val_rows), len(rows))

    def grow(new: Relabelled) -> int:
        nonlocal rows
        keep = new.scored
        of = np.repeat(np.arange(len(new.lengths)), new.lengths)[keep]
        problems = {k: v[of] for k, v in new.problems.items()}
        x = dataset.task.encode(dataset.body, new.posture[keep], as_problems(problems))
        weight = subset_weights(dataset.task, cfg.subset_weights, as_problems(problems)) if cfg.subset_weights else None
        rows = torch.cat([rows, pairs.append(x, new.target[keep].astype(np.float32), weight)])
        return len(new.lengths)

    return phased_training(
        model,
        objective,
        grow,
        cfg,
        Relabelling(
            cfg.relabel,
            dataset,
            planner,
            rollout,
            teacher_ids,
            seed,
            settle=0,
            field="training.relabel",
            val_ids=val_ids,
        ),
        checkpoint,
        generator,
        on_epoch,
    )

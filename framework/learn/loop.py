"""The epoch loop every training shares (:func:`fit`): the optimizer (Adam by default, or
the dissertation's momentum SGD with per-block learning-rate multipliers), lr decay, an
optional moving average of the weights, early stopping with the best weights kept, and a
checkpoint after every epoch (:mod:`.checkpoints`) so an interrupted run resumes where it
stopped. What an epoch does is the :class:`Objective` a kind of training hands it.
Deterministic for a seed on a machine.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from callosum.framework.configs import TrainingConfig
from callosum.framework.learn.checkpoints import discard_checkpoint, latest_checkpoint, save_checkpoint
from callosum.framework.learn.networks import Network
from callosum.framework.progress import console, progress_bar
from callosum.framework.store.metric import Metric


@dataclass
class TrainResult:
    """A training's learning curves (one value per epoch, all phases in order) and totals;
    ``relabelled``: sequences added by each relabelling round (round 1 first)."""

    train_loss: list[float]
    val_loss: list[float]
    seconds: float
    epochs: int
    samples: int  # training samples per epoch (of the last phase)
    samples_seen: float  # samples over all epochs
    relabelled: list[int] = field(default_factory=list)
    val_reached: list[float] = field(default_factory=list)  # with training.select: per epoch
    best: float = math.inf  # the kept epoch's criterion (validation loss, or 1 − reached)

    @property
    def metrics(self) -> list[Metric]:
        """As the database stores them: curves by epoch, then the totals."""
        out = [Metric("train_loss", e, v) for e, v in enumerate(self.train_loss)]
        out += [Metric("val_loss", e, v) for e, v in enumerate(self.val_loss)]
        out += [Metric("val_reached", e, v) for e, v in enumerate(self.val_reached)]
        out += [Metric("relabelled_sequences", r + 1, float(n)) for r, n in enumerate(self.relabelled)]
        return out + [
            Metric("train_seconds", 0, self.seconds),
            Metric("samples_per_s", 0, self.samples_seen / max(self.seconds, 1e-9)),
            Metric("epochs", 0, float(self.epochs)),
            Metric("train_samples", 0, float(self.samples)),
        ]


def make_optimizer(model: Network, cfg: TrainingConfig) -> torch.optim.Optimizer:
    unknown = set(cfg.layer_lr) - set(model.blocks)
    if unknown:
        raise ValueError(f"training.layer_lr names unknown blocks {sorted(unknown)}; blocks: {list(model.blocks)}")
    groups = [{"params": [model.blocks[b].weight], "lr": cfg.lr * cfg.layer_lr.get(b, 1.0)} for b in model.blocks]
    groups.append({"params": list(model.biases.parameters()), "lr": cfg.lr})
    if cfg.optimizer == "adam":
        return torch.optim.Adam(groups, lr=cfg.lr)
    return torch.optim.SGD(groups, lr=cfg.lr, momentum=cfg.momentum)


@dataclass
class Objective:
    """What one kind of training hands the shared loop: an epoch of updates (returns
    the mean training loss), the validation loss, samples per epoch, and (with
    ``training.select``) the reached fraction of closed-loop validation rollouts,
    which then chooses the epoch to keep instead of the loss."""

    epoch: Callable[[torch.optim.Optimizer, torch.Generator, int], float]
    validate: Callable[[], float]
    samples: int
    reached: Callable[[], float] | None = None


def fit(
    model: Network,
    objective: Objective,
    cfg: TrainingConfig,
    checkpoint: Path,
    generator: torch.Generator,
    on_epoch: Callable[[int, float], bool] | None = None,
) -> TrainResult:
    """The epoch loop every training shares: lr decay, early stopping on the validation
    loss (or, with ``objective.reached``, on 1 − the reached fraction) with the best
    weights kept, a progress bar, and a checkpoint after every epoch.

    ``checkpoint`` is written atomically after every epoch and removed at the end; if
    it exists (same config) when training starts, training resumes from it.
    ``on_epoch(epoch, seconds)`` may end training early by returning True (benchmarks).
    ``generator`` draws the shuffles (its state is checkpointed too).
    """
    optimizer = make_optimizer(model, cfg)
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=cfg.lr_decay)
    average = weight_average(model, optimizer, cfg.average)
    state: dict[str, Any] = {
        "epoch": 0,
        "best": math.inf,
        "bad": 0,
        "best_state": None,
        "history": [],
        "reached": [],
        "seconds": 0.0,
    }
    config = cfg.model_dump(mode="json")
    saved, source = latest_checkpoint(checkpoint)
    if saved is not None:
        if saved.get("config") == config:
            model.load_state_dict(saved["model"])
            optimizer.load_state_dict(saved["optimizer"])
            if average is not None:
                average.load_state_dict(saved["average"])
            scheduler.load_state_dict(saved["scheduler"])
            generator.set_state(saved["generator"])
            state = saved["state"]
            console.print(f"resuming training at epoch {state['epoch']} from {source}", markup=False, soft_wrap=True)
    with progress_bar(cfg.epochs, "training") as bar:
        bar(state["epoch"])
        while state["epoch"] < cfg.epochs and state["bad"] < cfg.patience:
            t0 = time.perf_counter()
            model.train()
            train = objective.epoch(optimizer, generator, state["epoch"])
            scheduler.step()
            model.eval()
            trained = None if average is None else swap_in(model, average)
            val = objective.validate()
            criterion = val
            if objective.reached is not None:
                state["reached"].append(objective.reached())
                criterion = 1.0 - state["reached"][-1]
            state["seconds"] += time.perf_counter() - t0
            state["history"].append((train, val))
            state["epoch"] += 1
            if criterion < state["best"] - 1e-12:
                state.update(best=criterion, bad=0, best_state={k: v.clone() for k, v in model.state_dict().items()})
            else:
                state["bad"] += 1
            stop = on_epoch is not None and on_epoch(state["epoch"], state["seconds"])  # sees what would be kept
            if trained is not None:
                model.load_state_dict(trained)  # training goes on from the weights as trained
            save_checkpoint(
                checkpoint,
                {
                    "config": config,
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(),
                    "generator": generator.get_state(),
                    "state": state,
                    **({} if average is None else {"average": average.state_dict()}),
                },
                keep_previous=True,
            )
            bar(1)
            bar.note(
                f"train {train:.3g}  val {val:.3g}" + (f"  reached {1 - criterion:.2%}" if state["reached"] else "")
            )
            if stop:
                break
    model.load_state_dict(state["best_state"])
    discard_checkpoint(checkpoint)
    epochs = state["epoch"]
    return TrainResult(
        [t for t, _ in state["history"]],
        [v for _, v in state["history"]],
        state["seconds"],
        epochs,
        objective.samples,
        epochs * objective.samples,
        val_reached=list(state["reached"]),
        best=state["best"],
    )


def weight_average(model: Network, optimizer: torch.optim.Optimizer, decay: float | None) -> AveragedModel | None:
    """An exponential moving average of ``model``'s weights (``training.average``),
    updated after every optimizer step; None without a decay."""
    if decay is None:
        return None
    average = AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(decay))
    optimizer.register_step_post_hook(lambda *_: average.update_parameters(model))
    return average


def swap_in(model: Network, average: AveragedModel) -> dict[str, torch.Tensor]:
    """Load the averaged weights into ``model``; return the weights as trained."""
    trained = {k: v.clone() for k, v in model.state_dict().items()}
    model.load_state_dict(average.module.state_dict())
    return trained

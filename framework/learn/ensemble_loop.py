"""The epoch loop of a row's ensemble (issue 31), whatever one of its epochs does: each
seed's early stopping, kept (best) weights, curves and time share, lr decay, and a
checkpoint after every epoch that an interrupted ensemble resumes from — what
:func:`~callosum.framework.learn.loop.fit` does for one seed, for the stacked rows
(S, P) of all of them. :func:`.ensemble_sequences.train_sequences_ensemble` runs its
epochs through it; the per-seed states it keeps are those :func:`.ensemble.finish`
turns into each seed's result. (The pairs ensemble's :func:`.ensemble.fit_ensemble`
runs the same loop written inline, its epoch ``draw_epoch`` + ``train_epoch``.)
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable

import torch

from callosum.framework.configs import TrainingConfig
from callosum.framework.learn.checkpoints import latest_checkpoint, save_checkpoint
from callosum.framework.learn.ensemble_optim import StackedAverage, StackedOptimizer
from callosum.framework.progress import console, progress_bar

SeedState = dict[str, Any]  # epoch, best, bad, kept, history [(train, val)], seconds, active


def counted(n: int) -> str:
    """``n`` seeds, as a progress line says it (one seed alone is a part of a row cut in parts)."""
    return f"{n} seed" if n == 1 else f"{n} seeds"


def epoch_loop(
    flat: torch.Tensor,
    optimizer: StackedOptimizer,
    average: StackedAverage | None,
    cfg: TrainingConfig,
    epoch: Callable[[list[int], int], list[float]],
    validate: Callable[[torch.Tensor], list[float]],
    generators: list[torch.Generator],
    config: dict[str, Any],
    checkpoint: Path | None,
    on_epoch: Callable[[int, int, float], bool] | None,
) -> tuple[torch.Tensor, list[SeedState]]:
    """Train the seeds' rows ``flat`` (S, P) in place until every seed has stopped;
    returns each seed's kept weights (S, P) and its state. ``epoch(live, number)`` runs
    epoch ``number`` of the live seeds (drawing from their ``generators``) and gives
    every seed's mean training loss; ``validate(weights)`` every seed's validation loss.
    A seed is kept at its least validation loss (of the average, with one), and stops
    after ``cfg.patience`` epochs without a better one, at ``cfg.epochs``, or when
    ``on_epoch(i, epoch, seconds)`` returns True. ``checkpoint`` is written after every
    epoch; training resumes from it when its ``config`` is this one's."""
    best = torch.zeros_like(flat)
    states: list[SeedState] = [
        {"epoch": 0, "best": math.inf, "bad": 0, "kept": False, "history": [], "seconds": 0.0, "active": True}
        for _ in generators
    ]
    saved, source = latest_checkpoint(checkpoint) if checkpoint is not None else (None, None)
    if saved is not None and saved.get("config") == config:
        flat.copy_(saved["flat"])
        best, states = saved["best"].to(flat.device), saved["states"]
        optimizer.load_state_dict(saved["optimizer"])
        if average is not None:
            average.load_state_dict(saved["average"])
        for g, state in zip(generators, saved["generators"]):
            g.set_state(state)
        console.print(f"resuming the ensemble at epoch {max(s['epoch'] for s in states)} from {source}", markup=False)
    with progress_bar(cfg.epochs, f"training {counted(len(states))}") as bar:
        bar(max(s["epoch"] for s in states))
        while any(s["active"] for s in states):
            t0 = time.perf_counter()
            live = [s for s, state in enumerate(states) if state["active"]]
            train = epoch(live, states[live[0]]["epoch"])  # the live seeds are all at one epoch
            optimizer.decay(cfg.lr_decay)  # ExponentialLR.step after every epoch
            kept = flat if average is None else average.weights  # the average is validated and kept
            val = validate(kept)
            share = (time.perf_counter() - t0) / len(live)
            for s in live:
                state = states[s]
                state["seconds"] += share
                state["history"].append((train[s], val[s]))
                state["epoch"] += 1
                if val[s] < state["best"] - 1e-12:
                    state.update(best=val[s], bad=0, kept=True)
                    best[s] = kept[s]
                else:
                    state["bad"] += 1
                stop = on_epoch is not None and on_epoch(s, state["epoch"], state["seconds"])
                state["active"] = not stop and state["epoch"] < cfg.epochs and state["bad"] < cfg.patience
            if checkpoint is not None:
                save_checkpoint(checkpoint, payload(config, flat, best, states, optimizer, average, generators), True)
            bar(1)
            bar.note(f"{counted(len(live))}  val {min(val[s] for s in live):.3g}..{max(val[s] for s in live):.3g}")
    return best, states


def payload(
    config: dict[str, Any],
    flat: torch.Tensor,
    best: torch.Tensor,
    states: list[SeedState],
    optimizer: StackedOptimizer,
    average: StackedAverage | None,
    generators: list[torch.Generator],
) -> dict[str, Any]:
    """What :func:`epoch_loop` resumes from (every tensor on the CPU)."""
    out = {"config": config, "flat": flat.cpu(), "best": best.cpu(), "states": states}
    out["optimizer"] = {k: v.cpu() if torch.is_tensor(v) else v for k, v in optimizer.state_dict().items()}
    out["generators"] = [g.get_state() for g in generators]
    if average is not None:
        out["average"] = {"weights": average.weights.cpu(), "counts": average.counts}
    return out

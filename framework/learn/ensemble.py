"""The seeds of one row trained together (issue 31): :func:`train_pairs_ensemble` trains
S stateless networks on one teacher set as one batched model in one process, each seed
exactly as :func:`~callosum.framework.learn.training.train_pairs` trains it alone
up to float rounding (its relabelling rounds included, :mod:`.ensemble_relabel`):

- its own initial weights (the models as built), its own pairs (its goal samples and
  loss weights, bit for bit :func:`~callosum.framework.learn.pairs.dataset_tensors`'
  with its seed), its own
  validation split and data order (its own ``torch.Generator``, seeded and drawn from
  as ``train_pairs`` and :func:`~callosum.framework.learn.loop.fit` draw);
- its own optimizer state, step count and weight average (:mod:`.ensemble_optim`: the
  arithmetic of ``torch.optim.Adam`` / ``SGD`` and ``AveragedModel`` on stacked rows),
  its own early stopping, best weights, curves and kept epoch.

The seeds' weights are the rows of one flat (S, P) tensor; a kernel
(:mod:`.ensemble_kernels`) computes every seed's minibatch loss and gradient at once.
Seeds share the batch shape (S, batch_size): a seed whose epoch has fewer minibatches
(fewer rows), whose last minibatch is short, or that has stopped is masked — its rows
weigh 0, its loss scale is 0 and the optimizer and average skip it — never dropped.
The teacher set's rows are stored once; only each seed's goal samples and loss weights
are its own. At the end each seed's kept weights are loaded back into its own network,
which is then stored exactly as a serial run's (:func:`.ensemble_runs.train_row`).

Only the matmuls' summation order differs from serial training (tests/test_ensemble.py
holds the weights to rtol 1e-4; they differ by ~1e-7), and not with the seed's row: a
seed trains the same bit for bit in any ensemble. The pairs and their minibatches are
:mod:`.ensemble_pairs`'. ``train_seconds`` of a seed is its share of each epoch's wall
time (the epoch's time over the seeds that trained in it), so the seeds' times add up
to the ensemble's.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

import torch

from callosum.framework.configs import RolloutConfig, TrainingConfig
from callosum.framework.learn.auxiliary import auxiliary_targets
from callosum.framework.learn.checkpoints import discard_checkpoint, load_checkpoint, save_checkpoint
from callosum.framework.learn.datasets import TeacherDataset
from callosum.framework.learn.ensemble_kernels import Kernel, make_kernel, pack, trainable_names
from callosum.framework.learn.ensemble_loop import epoch_loop
from callosum.framework.learn.ensemble_optim import StackedAverage, StackedOptimizer
from callosum.framework.learn.ensemble_pairs import EnsembleRows, EpochPlan, Validation, draw_epoch, ensemble_rows
from callosum.framework.learn.ensemble_relabel import new_pairs, relabel_round
from callosum.framework.learn.loop import TrainResult, make_optimizer
from callosum.framework.learn.networks import Network

if TYPE_CHECKING:
    from callosum.framework.contracts import Planner

GATHER_STEPS = 32  # minibatches gathered at once (6 seeds × 32 × 1,024 rows × 12 floats: 9 MB)


def check_ensemble(
    models: Sequence[Network],
    dataset: TeacherDataset,
    cfg: TrainingConfig,
    seeds: list[int],
    planner: Planner | None = None,
    rollout: RolloutConfig | None = None,
) -> None:
    """What an ensemble cannot train (yet): select, auxiliary losses; relabelling rounds
    without their planner and rollout rule."""
    if cfg.relabel is not None and (planner is None or rollout is None):
        raise ValueError("training.relabel needs the run's planner and rollout config")
    if cfg.select is not None:
        raise NotImplementedError(
            "training.select: the ensemble keeps epochs by validation loss; train with train_pairs"
        )
    if cfg.sequence is not None or any(m.recurrent for m in models):
        raise ValueError("the pair ensemble trains stateless networks; recurrent ones train through time")
    if len(models) != len(seeds) or not models:
        raise ValueError(f"{len(models)} models for {len(seeds)} seeds")
    if any(auxiliary_targets(m, dataset, cfg, s) is not None for m, s in zip(models, seeds)):
        raise NotImplementedError(
            "auxiliary losses: the ensemble trains the movement loss alone; train with train_pairs"
        )


def param_groups(models: Sequence[Network], cfg: TrainingConfig, kernel: Kernel) -> tuple[torch.Tensor, list[float]]:
    """Each element's group in a flat row (P,) and the groups' learning rates, read off
    the optimizer :func:`~callosum.framework.learn.loop.make_optimizer` builds (so the
    groups are the serial run's, ``training.layer_lr`` checked as there)."""
    optimizer = make_optimizer(models[0], cfg)
    name_of = {id(p): name for name, p in models[0].named_parameters()}
    marks = torch.full((1, kernel.n_params), -1.0)
    views = kernel.views(marks)
    for number, group in enumerate(optimizer.param_groups):
        for p in group["params"]:
            views[name_of[id(p)]].fill_(float(number))
    if (marks < 0).any():
        raise AssertionError("an ensemble weight belongs to no optimizer group")
    return marks[0].long(), [float(g["lr"]) for g in optimizer.param_groups]


def train_epoch(
    net: Kernel,
    rows: EnsembleRows,
    plan: EpochPlan,
    flat: torch.Tensor,
    optimizer: StackedOptimizer,
    average: StackedAverage | None,
) -> list[float]:
    """One epoch's minibatch steps of every seed in ``plan``; each one's mean training loss."""
    n_seeds, batch, width = flat.shape[0], plan.weight.shape[1] // plan.count.shape[0], rows.xy.shape[1]
    running = torch.zeros(n_seeds, dtype=torch.float64, device=flat.device)
    chunk = rows.xy
    for k in range(plan.count.shape[0]):
        if k % GATHER_STEPS == 0:  # the next minibatches' rows in one gather (faster than one each)
            at = plan.index[:, k * batch : (k + GATHER_STEPS) * batch]
            chunk = rows.xy.index_select(0, at.reshape(-1)).view(n_seeds, at.shape[1], width)
        xy = chunk[:, (k % GATHER_STEPS) * batch : (k % GATHER_STEPS + 1) * batch]
        loss, grad = net.loss_and_grad(
            flat,
            xy[..., : rows.n_inputs],
            xy[..., rows.n_inputs :],
            plan.weight[:, k * batch : (k + 1) * batch],
            plan.scale[k],
        )
        stepping = [s for s, n in plan.n_batches.items() if k < n]
        mask = None if len(stepping) == n_seeds else stepping
        optimizer.step(flat, grad, mask)
        if average is not None:
            average.update(flat, mask)
        running += loss.double() * plan.count[k].double()  # train_pairs: Σ loss.item() · len(idx)
    total = running.tolist()
    return [total[s] / max(1, plan.n_rows.get(s, 0)) for s in range(n_seeds)]


def train_pairs_ensemble(
    models: Sequence[Network],
    dataset: TeacherDataset,
    cfg: TrainingConfig,
    seeds: list[int],
    checkpoint: Path | None = None,
    on_epoch: Callable[[int, int, float], bool] | None = None,
    kernel: str = "auto",
    device: str | torch.device = "cpu",
    planner: Planner | None = None,
    rollout: RolloutConfig | None = None,
) -> list[TrainResult]:
    """Train ``models[i]`` with seed ``seeds[i]`` (each as ``train_pairs(models[i], dataset,
    cfg, _, seeds[i], planner=planner, rollout=rollout)`` would) all at once; each model
    ends holding its kept weights. Phase 0 trains on the teacher data, then each of
    ``training.relabel``'s rounds adds every seed's own relabelled rows
    (:mod:`.ensemble_relabel`) and trains a phase on them, as
    :func:`~callosum.framework.learn.phases.phased_training` does for one seed.
    ``checkpoint``: the ensemble's checkpoint, written after every epoch and removed at
    the end, with each finished phase's result beside it until the end; training resumes
    from them (same config, seeds and kernel). ``on_epoch(i, epoch, seconds)`` may stop
    seed i's phase (returning True). ``kernel``: "auto", "bmm" or "vmap"
    (:func:`.ensemble_kernels.make_kernel`); ``device``: where the stacked weights and the
    rows live (CPU by default; the draws stay on the CPU)."""
    from callosum.framework.learn.phases import merge_phases, phase_file

    check_ensemble(models, dataset, cfg, seeds, planner, rollout)
    device = torch.device(device)
    rows, generators = ensemble_rows(dataset, cfg, float(models[0].output_scale), seeds)
    net = make_kernel(models, kernel).to(device)
    rows.to(device)
    phases = [ensemble_phase(models, net, rows, generators, cfg, seeds, checkpoint, 0, on_epoch)]
    relabel = cfg.relabel
    for number in range(1, 1 + (relabel.rounds if relabel else 0)):
        assert relabel is not None and planner is not None and rollout is not None  # check_ensemble
        round_ = relabel_round(
            models,
            dataset,
            planner,
            rollout,
            relabel,
            target=cfg.target,
            teacher_ids=rows.teacher_ids,
            seeds=seeds,
            number=number,
        )
        scale = float(models[0].output_scale)
        relabelled, extra = list[int](), list[tuple[torch.Tensor, torch.Tensor] | None]()
        for new, mean in zip(round_, rows.weight_mean):  # one seed's sequences at a time, made rows
            relabelled.append(0 if new is None else len(new.lengths))
            extra.append(None if new is None else new_pairs(new, dataset, cfg, scale, mean))
            del new
        rows.grow(extra)
        del extra
        phase_cfg = cfg.model_copy(update={"epochs": relabel.epochs, "patience": relabel.epochs, "lr": relabel.lr})
        results = ensemble_phase(models, net, rows, generators, phase_cfg, seeds, checkpoint, number, on_epoch)
        for result, count in zip(results, relabelled):
            result.relabelled.append(count)
        phases.append(results)
    if checkpoint is not None:
        for number in range(len(phases)):
            phase_file(checkpoint, number).unlink(missing_ok=True)
    return [merge_phases([phase[s] for phase in phases]) for s in range(len(models))]


def ensemble_phase(
    models: Sequence[Network],
    net: Kernel,
    rows: EnsembleRows,
    generators: list[torch.Generator],
    cfg: TrainingConfig,
    seeds: list[int],
    checkpoint: Path | None,
    number: int,
    on_epoch: Callable[[int, int, float], bool] | None,
) -> list[TrainResult]:
    """One phase of every seed (:func:`fit_ensemble` from the models' weights as they
    stand), or its stored result when an earlier attempt finished it."""
    from callosum.framework.learn.phases import phase_file

    config = {"training": cfg.model_dump(mode="json"), "seeds": list(seeds), "kernel": net.name, "phase": number}
    done = None if checkpoint is None else phase_file(checkpoint, number)
    saved = None if done is None else load_checkpoint(done)
    if saved is not None and saved.get("config") == config:
        for model, weights in zip(models, saved["models"]):
            model.load_state_dict(weights)
            model.eval()
        for g, state in zip(generators, saved["generators"]):
            g.set_state(state)
        return [TrainResult(**r) for r in saved["results"]]
    working = checkpoint
    if checkpoint is not None and number:
        working = checkpoint.with_name(f"{checkpoint.stem}.{number}{checkpoint.suffix}")
    results = fit_ensemble(models, net, rows, generators, cfg, config, working, on_epoch)
    if done is not None:
        payload = {
            "config": config,
            "models": [m.state_dict() for m in models],
            "generators": [g.get_state() for g in generators],
            "results": [dataclasses.asdict(r) for r in results],
        }
        save_checkpoint(done, payload)
    return results


def fit_ensemble(
    models: Sequence[Network],
    net: Kernel,
    rows: EnsembleRows,
    generators: list[torch.Generator],
    cfg: TrainingConfig,
    config: dict[str, Any],
    checkpoint: Path | None,
    on_epoch: Callable[[int, int, float], bool] | None,
) -> list[TrainResult]:
    """Every seed's epoch loop at once (``loop.fit``'s, seed by seed,
    :func:`.ensemble_loop.epoch_loop`): a fresh optimizer and weight average from the
    models' weights; each seed's best epoch loaded back into its model."""
    device = rows.xy.device
    for m in models:
        m.train()  # as fit does before each epoch (a network may prepare itself here)
    group, lrs = param_groups(models, cfg, net)
    flat = pack(net, models).to(device)
    optimizer = StackedOptimizer(cfg.optimizer, len(models), group.to(device), lrs, cfg.momentum)
    average = None if cfg.average is None else StackedAverage(flat, cfg.average)
    validate = Validation(rows, device)

    def epoch(live: list[int], _: int) -> list[float]:
        return train_epoch(
            net, rows, draw_epoch(rows, live, generators, cfg.batch_size, device), flat, optimizer, average
        )

    best, states = epoch_loop(
        flat, optimizer, average, cfg, epoch, lambda w: validate(net, w), generators, config, checkpoint, on_epoch
    )
    return finish(models, net, best, states, [len(t) for t in rows.train], checkpoint)


def finish(
    models: Sequence[Network],
    net: Kernel,
    best: torch.Tensor,
    states: list[dict[str, Any]],
    samples: Sequence[int],
    checkpoint: Path | None,
) -> list[TrainResult]:
    """Load each seed's kept weights into its network; each seed's result (``samples``:
    its training samples per epoch)."""
    results = []
    views = net.views(best.cpu())
    for s, (model, state) in enumerate(zip(models, states)):
        if not state["kept"]:
            raise RuntimeError(f"seed {s} of the ensemble never had a finite validation loss: no weights to keep")
        weights = model.state_dict()
        weights.update({name: views[name][s].clone() for name in trainable_names(model)})
        model.load_state_dict(weights)
        model.eval()
        results.append(
            TrainResult(
                [t for t, _ in state["history"]],
                [v for _, v in state["history"]],
                state["seconds"],
                state["epoch"],
                samples[s],
                state["epoch"] * samples[s],
                best=state["best"],
            )
        )
    if checkpoint is not None:
        discard_checkpoint(checkpoint)
    return results

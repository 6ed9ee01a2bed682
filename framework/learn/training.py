"""Training networks on teacher datasets, shared by every architecture.

Minibatch training of (input, teacher output) pairs in random order (Adam by default,
or the dissertation's momentum SGD with per-block learning-rate multipliers), early
stopping on a validation split of whole trajectories, and a checkpoint after every epoch
so an interrupted run resumes where it stopped. Deterministic for a seed on a machine.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import math
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from callosum.framework.store.atomic import atomic_path
from callosum.framework.configs import RelabelConfig, RolloutConfig, SelectConfig, TrainingConfig
from callosum.framework.contracts import Problems, as_problems
from callosum.framework.learn.auxiliary import auxiliary_loss, auxiliary_targets
from callosum.framework.learn.datasets import TeacherDataset
from callosum.framework.learn.relabel import Relabelled, own_rollout_sequences
from callosum.framework.drive.rollout import drive
from callosum.framework.drive.scoring import score
from callosum.framework.learn.networks import Network
from callosum.framework.progress import console, progress_bar
from callosum.framework.store.metric import Metric

if TYPE_CHECKING:
    from collections.abc import Mapping

    from callosum.framework.contracts import Planner, Task

ENCODE_CHUNK = 500_000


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


def goal_samples(dataset: TeacherDataset, cfg: TrainingConfig, seed: int) -> dict[str, np.ndarray]:
    """Teacher samples around each trajectory's final posture g: q = g + N(0, spread²),
    teacher output g − q (the planner's own −∇V there: its furthest visible path point
    is the end itself), kept only where that straight line is exactly collision-free and
    in range. They teach the precise final approach that a few end samples per
    trajectory cannot (networks otherwise stop a degree or two short)."""
    a, body = dataset.arrays, dataset.body
    ids = np.asarray(a["trajectory"])
    last = len(ids) - 1 - np.unique(ids[::-1], return_index=True)[1]
    final = np.repeat(np.asarray(a["posture"], dtype=float)[last], cfg.goal_samples, axis=0)
    traj = np.repeat(ids[last], cfg.goal_samples)
    q = final + np.random.default_rng(seed).normal(0.0, cfg.goal_spread, size=final.shape)
    keep = body.segment_clear(q, final) & body.in_bounds(q)
    g = (final - q)[keep]
    delta = np.where(np.linalg.norm(g, axis=1, keepdims=True) > 1.0, g / np.linalg.norm(g, axis=1, keepdims=True), g)
    return {"posture": q[keep], "trajectory": traj[keep], "gradient": g, "delta": delta}


@dataclass
class Pairs:
    """(input, scaled teacher output, loss weight) rows of a stateless training; rows
    appended later (:meth:`append`) are weighted on the teacher set's scale."""

    x: torch.Tensor
    y: torch.Tensor
    w: torch.Tensor
    output_scale: float
    loss_floor: float
    weight_mean: float

    def append(self, x: np.ndarray, raw: np.ndarray, weight: np.ndarray | None = None) -> torch.Tensor:
        """Add rows (inputs, teacher outputs in output units, and their subset weights,
        if any); returns their indices."""
        start = len(self.x)
        w = loss_weights(raw, self.loss_floor) / self.weight_mean
        w = w if weight is None else w * weight
        self.x = torch.cat([self.x, torch.from_numpy(x.astype(np.float32))])
        self.y = torch.cat([self.y, torch.from_numpy((raw / self.output_scale).astype(np.float32))])
        self.w = torch.cat([self.w, torch.from_numpy(w.astype(np.float32))])
        return torch.arange(start, len(self.x))


def loss_weights(raw: np.ndarray, floor: float) -> np.ndarray:
    """1 / max(|teacher output|, floor)², unnormalised (see ``TrainingConfig.loss_floor``)."""
    return 1.0 / np.maximum(np.linalg.norm(raw, axis=-1), floor) ** 2


def subset_weights(task: Task, weights: Mapping[str, float] | None, problems: Problems) -> np.ndarray:
    """Per-problem loss weights of ``training.subset_weights``: the product of the
    weights of the task's subsets that hold a problem, 1 where none does. Unnormalised:
    each training divides its samples' weights by their mean over the teacher set, so
    the loss keeps its scale (and the gradient clip its meaning)."""
    out = np.ones(len(problems["start"]))
    subsets = getattr(task, "subsets", {})
    for name, weight in (weights or {}).items():
        out = np.where(np.asarray(subsets[name](problems), dtype=bool), out * weight, out)
    return out


def dataset_tensors(dataset: TeacherDataset, cfg: TrainingConfig, output_scale: float, seed: int = 0) -> Pairs:
    """All inputs (encoded in chunks to bound memory), scaled teacher outputs, and the
    per-sample loss weights; goal samples, if asked for, come after the dataset's."""
    n = len(dataset)
    extra = goal_samples(dataset, cfg, seed) if cfg.goal_samples else None
    m = 0 if extra is None else len(extra["posture"])
    x = torch.empty((n + m, dataset.task.n_inputs), dtype=torch.float32)
    for lo in range(0, n, ENCODE_CHUNK):
        hi = min(lo + ENCODE_CHUNK, n)
        x[lo:hi] = torch.from_numpy(dataset.inputs(slice(lo, hi)))
    raw = np.asarray(dataset.arrays[cfg.target], dtype=np.float32)
    if extra is not None:
        problems = {k: v[extra["trajectory"]] for k, v in dataset.problems.items()}
        x[n:] = torch.from_numpy(
            dataset.task.encode(dataset.body, extra["posture"], as_problems(problems)).astype(np.float32)
        )
        raw = np.concatenate([raw, extra[cfg.target].astype(np.float32)])
    y = torch.from_numpy(raw / output_scale)
    weights = loss_weights(raw, cfg.loss_floor)
    if cfg.subset_weights:
        traj = np.asarray(dataset.arrays["trajectory"], dtype=np.int64)
        traj = traj if extra is None else np.concatenate([traj, extra["trajectory"]])
        per_problem = subset_weights(dataset.task, cfg.subset_weights, as_problems(dataset.problems))
        weights = (weights * per_problem[traj]).astype(np.float32)
    w = torch.from_numpy(weights)
    mean = float(w.mean())
    return Pairs(x, y, w / mean, output_scale, cfg.loss_floor, mean)


def weighted_mse(out: torch.Tensor, y: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    return (w[:, None] * (out - y) ** 2).mean()


def validation_trajectories(n_traj: int, fraction: float, generator: torch.Generator) -> torch.Tensor:
    """A random ``fraction`` (at least one) of the trajectories, as a boolean mask."""
    val_traj = torch.randperm(n_traj, generator=generator)[: max(1, math.ceil(fraction * n_traj))]
    is_val = torch.zeros(n_traj, dtype=torch.bool)
    is_val[val_traj] = True
    return is_val


def split_by_trajectory(
    dataset: TeacherDataset, fraction: float, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample indices of training and validation sets; whole trajectories go to one side."""
    is_val = validation_trajectories(dataset.n_trajectories, fraction, generator)
    sample_val = is_val[torch.from_numpy(np.asarray(dataset.arrays["trajectory"], dtype=np.int64))]
    return torch.nonzero(~sample_val).squeeze(1), torch.nonzero(sample_val).squeeze(1)


def make_optimizer(model: Network, cfg: TrainingConfig) -> torch.optim.Optimizer:
    unknown = set(cfg.layer_lr) - set(model.blocks)
    if unknown:
        raise ValueError(f"training.layer_lr names unknown blocks {sorted(unknown)}; blocks: {list(model.blocks)}")
    groups = [{"params": [model.blocks[b].weight], "lr": cfg.lr * cfg.layer_lr.get(b, 1.0)} for b in model.blocks]
    groups.append({"params": list(model.biases.parameters()), "lr": cfg.lr})
    if cfg.optimizer == "adam":
        return torch.optim.Adam(groups, lr=cfg.lr)
    return torch.optim.SGD(groups, lr=cfg.lr, momentum=cfg.momentum)


def _mean_loss(model: Network, x: torch.Tensor, y: torch.Tensor, w: torch.Tensor, rows: torch.Tensor) -> float:
    total = 0.0
    with torch.no_grad():
        for lo in range(0, len(rows), 65536):
            idx = rows[lo : lo + 65536]
            total += float(weighted_mse(model(x[idx]), y[idx], w[idx])) * len(idx)
    return total / max(1, len(rows))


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


class CheckpointWarning(UserWarning):
    """A checkpoint could not be read or failed its checksum and was set aside: training
    goes on from the previous checkpoint, or starts over."""


CHECKPOINT_HEADER = b"callosum-checkpoint sha256="  # then 64 hex digits, a newline, the torch payload


def previous_checkpoint(path: Path) -> Path:
    """Where the checkpoint ``path`` replaced is kept (``checkpoint.pt.prev``)."""
    return path.with_name(path.name + ".prev")


def save_checkpoint(path: Path, payload: dict[str, Any], keep_previous: bool = False) -> None:
    """Write ``payload`` to ``path`` atomically, behind a header line holding the sha256
    of its bytes, so that a bit flipped later is found before a resume. With
    ``keep_previous`` the checkpoint it replaces stays as :func:`previous_checkpoint`, the
    one to fall back on when the latest fails its check."""
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(CHECKPOINT_HEADER + hashlib.sha256(data).hexdigest().encode() + b"\n")
            fh.write(data)
        if keep_previous and path.exists():
            os.replace(path, previous_checkpoint(path))  # a crash before the next rename: prev is the latest


def read_checkpoint(path: Path) -> dict[str, Any]:
    """The payload of checkpoint ``path``, verified against its checksum; ValueError
    (saying why) for a file that fails it, has none or cannot be unpickled."""
    blob = path.read_bytes()
    head, _, data = blob.partition(b"\n")
    if not head.startswith(CHECKPOINT_HEADER):
        raise ValueError("no checksum header (not a checkpoint, or one of an older callosum)")
    recorded, found = head[len(CHECKPOINT_HEADER) :].decode(errors="replace"), hashlib.sha256(data).hexdigest()
    if found != recorded:
        raise ValueError(f"checksum mismatch: sha256 {found[:12]}…, recorded {recorded[:12]}…")
    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__) from None


def load_checkpoint(path: Path) -> dict[str, Any] | None:
    """The payload of :func:`latest_checkpoint` (None when there is none)."""
    return latest_checkpoint(path)[0]


def latest_checkpoint(path: Path) -> tuple[dict[str, Any] | None, Path]:
    """The latest good checkpoint and its file: ``path``, else the one before it
    (:func:`previous_checkpoint`), each verified against its checksum; None when neither
    is there or good. A file that fails (bit-flipped, truncated, without a checksum) is
    set aside as ``NAME.corrupt`` with a warning naming it, so that training goes on
    from the last good checkpoint, or starts over, instead of trusting it or failing the
    same way on every retry."""
    bad: list[tuple[Path, str]] = []
    found: dict[str, Any] | None = None
    used = path
    for candidate in (path, previous_checkpoint(path)):
        if not candidate.exists():
            continue
        try:
            found, used = read_checkpoint(candidate), candidate
            break
        except (OSError, ValueError) as exc:
            bad.append((candidate, str(exc)))
    for candidate, reason in bad:
        aside = candidate.with_name(candidate.name + ".corrupt")
        os.replace(candidate, aside)
        then = f"training resumes from {used}" if found is not None else "training starts over"
        warnings.warn(
            f"checkpoint {candidate} is unreadable ({reason}); discarded (kept as {aside.name}), {then}",
            CheckpointWarning,
            stacklevel=3,
        )
    return found, used


def discard_checkpoint(path: Path) -> None:
    """Remove a finished training's checkpoint and the one before it."""
    path.unlink(missing_ok=True)
    previous_checkpoint(path).unlink(missing_ok=True)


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
    """Train a stateless network on shuffled (input, teacher) pairs (see :func:`fit`),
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

        return Objective(epoch, lambda: _mean_loss(model, pairs.x, pairs.y, pairs.w, val_rows), len(rows))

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

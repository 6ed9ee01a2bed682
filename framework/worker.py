"""One run of a study, computed wherever the executor puts it: its components built
(:mod:`.resolve`), a planner evaluated, or a network trained (or taken from the cache)
and evaluated, and what came of it sent back as an :class:`Outcome` (picklable) for the
driver (:mod:`.runner`) to record. A run writes its artifacts in the folder of its own
attempt (:attr:`Job.out_dir`).
"""

from __future__ import annotations

import shutil
import time
import traceback
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np

from callosum.framework.contracts import as_problems, problem_arrays
from callosum.framework.store.cores import borrowing
from callosum.framework.drive.protocol import (
    evaluation_problems,
    outcome_metrics,
    path_metrics,
    planner_reference,
    step_budget,
    strict_metrics,
)
from callosum.framework.drive.scoring import Scores, score
from callosum.framework.progress import progress_bar, running, stage
from callosum.framework.resolve import RunComponents, resolve
from callosum.framework.store import atomic, db
from callosum.framework.store.metric import Metric
from callosum.framework.study import RunSpec

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Problems, Task
    from callosum.framework.drive.rollout import Evaluation
    from callosum.framework.drive.trajectories import Trajectories

MIN_FREE_BYTES = 64 << 20  # a run does not start with less free space for its artifacts


@dataclass(frozen=True)
class Job:
    """What a worker receives: the resolved run spec, the run's folder (checkpoints,
    recorded artifacts) and this attempt's name (the folder it writes artifacts in)."""

    spec: RunSpec
    run_dir: Path
    attempt: str = "local"
    rebuild: bool = False  # named by --rebuild: a finished row is replaced once the result agrees
    row: tuple[RunSpec, ...] = ()  # the runs whose networks train with this one's, as one ensemble
    device: str = "cpu"  # the study's: where networks train

    @property
    def out_dir(self) -> Path:
        return self.run_dir / f"attempt-{self.attempt}"


@dataclass
class Outcome:
    """What a worker sends back: a result or an error, with its wall-clock span."""

    result: db.RunResult | None
    error: str | None
    started_at: datetime
    finished_at: datetime


@dataclass(frozen=True)
class RunContext:
    """One run being computed: its spec, its components (built once), the folder its
    artifacts go to and the folder its training checkpoint lives in (which outlives an
    attempt)."""

    spec: RunSpec
    parts: RunComponents
    out_dir: Path
    checkpoints: Path
    row: tuple[RunSpec, ...] = ()
    device: str = "cpu"

    def record(
        self, problems: Problems, traj: Trajectories, scores: Scores, hidden: dict[str, np.ndarray] | None = None
    ) -> list[tuple[str, Path]]:
        """The first ``evaluation.record`` rollouts as a rerun recording (an artifact) and,
        for a network run, as a trajectories figure (``trajectories.png``, ~0.3 s)."""
        spec, body, task = self.spec, self.parts.body, self.parts.task
        k = min(spec.evaluation.record, len(traj))
        if not k:
            return []
        stage(f"recording {k} rollouts (a rerun file{' and a figure' if spec.architecture is not None else ''})")
        from callosum.framework.drive.recording import record_rollouts  # rerun and pandas: loaded when recording

        # a chained evaluation's trajectories are the chains' first movements: problems 0, c, 2c …
        chain = (spec.evaluation.chain or 1) if spec.architecture is not None else 1
        rows = np.arange(k) * chain
        shown = as_problems({name: np.asarray(v)[rows] for name, v in problem_arrays(problems).items()})
        outcomes = [str(o) for o in scores.outcome[rows]]
        goals = task.goal_postures(body, shown)
        goals = np.where(np.isnan(goals), traj.final()[:k], goals)  # touch tasks: the posture found
        path = record_rollouts(
            self.out_dir / "rollouts.rrd",
            body,
            traj.postures[:k],
            traj.lengths[:k],
            goals,
            outcomes,
            targets=shown.get("targets"),  # NaN where absent: left out of the recording
            activations={name: acts[:k] for name, acts in (hidden or {}).items()} or None,
            run=spec.key,
            label=spec.label,
            config=spec.resolved(),
        )
        artifacts = [("rollouts", path)]
        if spec.architecture is not None:
            from callosum.framework.figures import rollouts as figure

            sample = figure.sample_of(spec.label or spec.key[:8], body, task, shown, traj, outcomes)
            artifacts.append((figure.ARTIFACT, figure.write_figure(self.out_dir / "trajectories.png", sample)))
        return artifacts


def evaluate_planner(ctx: RunContext) -> db.RunResult:
    """Plan ``evaluation.n`` sampled problems, score them and record sample rollouts."""
    spec, body, task, planner = ctx.spec, ctx.parts.body, ctx.parts.task, ctx.parts.planner
    assert spec.planner is not None and planner is not None, f"run {spec.key} has no planner to evaluate"
    stage(f"sampling {spec.evaluation.n} evaluation problems ({spec.task.name})")
    problems = evaluation_problems(spec, body, task)
    stage(f"planning them with {spec.planner.name}")
    t0 = time.perf_counter()
    with progress_bar(spec.evaluation.n, f"planning ({spec.planner.name})") as advance, borrowing():
        traj = planner.plan(body, task, problems, progress=advance)
    plan_s = time.perf_counter() - t0
    stage(f"scoring {len(traj)} trajectories")
    scores = score(body, task, problems, traj)
    metrics = outcome_metrics(scores, traj.final(), traj.steps, task.goal_postures(body, problems))
    if spec.evaluation.strict:  # a planner's path does not depend on the reading: re-read it
        metrics += strict_metrics(score(body, task, problems, traj, strict=True))
    metrics += [Metric("plan_ms_per_task", 0, 1000 * plan_s / len(traj))]
    return db.RunResult(metrics=metrics, artifacts=ctx.record(problems, traj, scores))


def train_and_evaluate(ctx: RunContext) -> db.RunResult:
    """Train the run's network on its planner's teacher set or by its trainer (or reuse
    the identical training of another run), then drive the body with it on ``evaluation.n`` novel
    problems and score every trajectory."""
    import torch

    from callosum.framework.drive.scored import score_network, scored_network
    from callosum.framework.learn.networks import save_weights

    # One torch thread: these networks are far too small to gain from intra-op threads,
    # and numba's OpenMP layer (planning, scoring) raises the shared OpenMP team size,
    # which in a pool of workers oversubscribed the cores and made training 4x slower.
    torch.set_num_threads(1)
    spec, body, task = ctx.spec, ctx.parts.body, ctx.parts.task
    # the network as scored: trained (or from the cache), the run's lesions cut
    assert spec.architecture is not None, f"run {spec.key} has no network to train"
    stage(f"training its {spec.architecture.name} network (or loading it from the cache)")

    def plan_ahead(free: Callable[[], bool]) -> None:
        plan_row_ahead(spec, ctx.row, body, task, free)

    train_row_first(ctx, plan_ahead if spec.planner is not None else None)
    net = scored_network(
        spec, body, task, run_dir=ctx.checkpoints, planner=ctx.parts.planner, builder=ctx.parts.architecture
    )
    model, training_metrics = net.model, net.training
    weights = save_weights(ctx.out_dir / "weights.pt", model, {"run": spec.key, "config": spec.resolved()})
    stage(f"sampling {spec.evaluation.n} evaluation problems ({spec.task.name})")
    problems = evaluation_problems(spec, body, task)
    reference = None  # a trainer's run without a planner: every task gets rollout.max_steps
    if spec.planner is not None:
        stage(f"planning their reference paths with {spec.planner.name} (cached after)")
        reference = planner_reference(spec, body, task, problems)
    budget = step_budget(spec, reference, len(problems["start"]))
    k = min(spec.evaluation.record, spec.evaluation.n)

    def roll_out(strict: bool) -> Evaluation:
        """Every evaluation problem driven and scored, chained or not, loose or strict."""
        stage(f"evaluating the network on {spec.evaluation.n} problems{' (strict)' if strict else ''}")
        return score_network(net, problems, budget=budget, strict=strict, keep_hidden=0 if strict else k)

    t0 = time.perf_counter()
    ev = roll_out(strict=False)
    eval_s = time.perf_counter() - t0
    metrics = outcome_metrics(ev.scores, ev.finals, ev.steps, task.goal_postures(body, problems)) + training_metrics
    metrics += path_metrics(reference, ev.scores, ev.steps) if reference is not None else []
    if spec.evaluation.strict:  # its own rollout: the loose one stops at the first loose reach
        strict = roll_out(strict=True)
        metrics += strict_metrics(strict.scores)
    low, high = ev.mean_step_ci()
    metrics += [Metric(f"mean_step_theta{j + 1}", 0, float(v)) for j, v in enumerate(ev.mean_step)]
    metrics += [
        Metric(f"mean_step_theta{j + 1}_ci{end}", 0, float(v))
        for end, bound in (("_lo", low), ("_hi", high))
        for j, v in enumerate(bound)
    ]
    metrics += [
        Metric("evaluation_seconds", 0, eval_s),
        Metric("rollouts_per_s", 0, spec.evaluation.n / eval_s),
        Metric("weights_bytes", 0, float(weights.stat().st_size)),
        Metric("parameters", 0, float(model.n_parameters())),
    ]
    artifacts = [("weights", weights)] + ctx.record(problems, ev.first, ev.scores, ev.hidden)
    return db.RunResult(metrics=metrics, artifacts=artifacts)


def plan_row_ahead(
    spec: RunSpec, row: tuple[RunSpec, ...], body: Body, task: Task, free: Callable[[], bool]
) -> list[str]:
    """While ``spec``'s row trains in another worker: the evaluation references (cached)
    of ``spec``, then of the row's other runs, last first (the trainer evaluates from
    the first on), until ``free()`` says the row is trained; the keys planned, in order."""
    assert spec.planner is not None
    stage(f"its row trains elsewhere: planning its row's reference paths with {spec.planner.name} meanwhile")
    planned = []
    for other in (spec, *reversed([r for r in row if r.key != spec.key])):
        planner_reference(other, body, task, evaluation_problems(other, body, task))
        planned.append(other.key)
        if free():
            return planned
    stage(f"{len(planned)} reference paths planned; waiting for its row, its cores lent to the worker training it")
    return planned


def train_row_first(ctx: RunContext, while_waiting: Callable[[Callable[[], bool]], None] | None = None) -> None:
    """Where the run's network trains in a seed ensemble (:mod:`~callosum.framework.learn.ensemble_runs`),
    train its row (its own seed alone when it has none) into the cache, on the study's
    device; the run then takes its network from the cache (``while_waiting``: called
    first when another worker is training the row). Otherwise nothing: the run
    trains alone, on the CPU, as :func:`~callosum.framework.learn.trained.trained_network` does."""
    from callosum.framework.learn.ensemble_rules import ensemble_trains
    from callosum.framework.learn.ensemble_runs import ensemble_reason, train_row
    from callosum.framework.learn.trained import build_network

    spec, body, task = ctx.spec, ctx.parts.body, ctx.parts.task
    if not ensemble_trains(spec, build_network(spec, body, task, ctx.parts.architecture)):
        if ctx.device != "cpu":
            raise ValueError(f"device {ctx.device!r}: only networks trained in a seed ensemble train on a GPU")
        return
    check_device(ctx.device)
    row = ctx.row if ctx.row and ensemble_reason(ctx.row) is None else (spec,)
    if len(row) > 1:
        stage(f"training its row's {len(row)} seeds as one ensemble (on {ctx.device})")
    train_row(
        row, body, task, ctx.checkpoints / "row", ctx.parts.planner, ctx.parts.architecture, ctx.device, while_waiting
    )


def check_device(device: str) -> None:
    """Fail a run at once, in one line, when its study's device is not on this machine."""
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: torch sees no CUDA device on this machine (the study's 'device')")


def execute(job: Job) -> Outcome:
    """Run one job, catching its failure so the study goes on (picklable for pools)."""
    started = datetime.now(timezone.utc)
    try:
        with running(f"run {job.spec.key} {job.spec.label or ''}".rstrip()):  # its stage lines name it
            if job.spec.planner is None and job.spec.architecture is None:
                raise ValueError("this run names no planner: nothing to evaluate")
            check_writable(job.out_dir)
            ctx = RunContext(job.spec, resolve(job.spec), job.out_dir, job.run_dir, job.row, job.device)
            result = evaluate_planner(ctx) if job.spec.architecture is None else train_and_evaluate(ctx)
        error = None
    except Exception:
        result, error = None, traceback.format_exc(limit=8)
    return Outcome(result, error, started, datetime.now(timezone.utc))


def check_writable(directory: Path, min_free: int | None = None) -> None:
    """Fail a run before it computes anything when its artifacts could not be written:
    the folder must be creatable and writable, with ``min_free`` bytes free (a full disk
    otherwise fails the run only at its end, after the work is done)."""
    min_free = MIN_FREE_BYTES if min_free is None else min_free
    directory.mkdir(parents=True, exist_ok=True)
    free = shutil.disk_usage(directory).free
    if free < min_free:
        raise OSError(f"{directory}: {free / 2**20:.1f} MiB free, a run needs {min_free / 2**20:.0f} MiB")
    atomic.check_writable(directory / "artifact")

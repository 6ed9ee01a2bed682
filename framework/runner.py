"""Running a study: expand to runs, skip finished ones, execute, write one transaction each.

Each run is claimed in the database first, so concurrent drivers of one study share its
runs instead of racing; a claim lives as long as its driver's heartbeat. A run writes its
artifacts in a folder of its own attempt; the driver moves them into the run's folder
when it records the run, so a second driver never replaces files the first one recorded.
"""

from __future__ import annotations

import shutil
import threading
import time
import traceback
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Iterator

import numpy as np
from sqlalchemy.exc import DBAPIError, SQLAlchemyError

from callosum.framework.contracts import as_problems, problem_arrays
from callosum.framework.drive.protocol import (
    evaluation_problems,
    outcome_metrics,
    path_metrics,
    planner_reference,
    step_budget,
    strict_metrics,
)
from callosum.framework.drive.recording import record_rollouts
from callosum.framework.drive.scoring import Scores, score
from callosum.framework.learn.trained import network_meta
from callosum.framework.plugins import registry
from callosum.framework.progress import console, progress_bar
from callosum.framework.resolve import RunComponents, resolve
from callosum.framework.store import atomic, db
from callosum.framework.store.cache import content_key
from callosum.framework.store.db import DEFAULT_ARTIFACTS
from callosum.framework.store.metric import Metric
from callosum.framework.study import RunSpec, Study
from callosum.framework.study.names import run_folder

if TYPE_CHECKING:
    from callosum.framework.contracts import Problems
    from callosum.framework.drive.rollout import Evaluation
    from callosum.framework.drive.trajectories import Trajectories

HEARTBEAT_S = 10.0  # a driver refreshes its claims this often...
STALE_AFTER_S = 60.0  # ...and one silent this long (locks aside) is taken over; on this host, once its driver dies
MIN_FREE_BYTES = 64 << 20  # a run does not start with less free space for its artifacts


@dataclass(frozen=True)
class Job:
    """What a worker receives: the resolved run spec, the run's folder (checkpoints,
    recorded artifacts) and this attempt's name (the folder it writes artifacts in)."""

    spec: RunSpec
    run_dir: Path
    attempt: str = "local"
    rebuild: bool = False  # named by --rebuild: a finished row is replaced once the result agrees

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

    def record(
        self, problems: Problems, traj: Trajectories, scores: Scores, hidden: dict[str, np.ndarray] | None = None
    ) -> list[tuple[str, Path]]:
        """The first ``evaluation.record`` rollouts as a rerun recording (an artifact) and,
        for a network run, as a trajectories figure (``trajectories.png``, ~0.3 s)."""
        spec, body, task = self.spec, self.parts.body, self.parts.task
        k = min(spec.evaluation.record, len(traj))
        if not k:
            return []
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
    problems = evaluation_problems(spec, body, task)
    t0 = time.perf_counter()
    with progress_bar(spec.evaluation.n, f"planning ({spec.planner.name})") as advance:
        traj = planner.plan(body, task, problems, progress=advance)
    plan_s = time.perf_counter() - t0
    scores = score(body, task, problems, traj)
    metrics = outcome_metrics(scores, traj.final(), traj.steps, task.goal_postures(body, problems))
    if spec.evaluation.strict:  # a planner's path does not depend on the reading: re-read it
        metrics += strict_metrics(score(body, task, problems, traj, strict=True))
    metrics += [Metric("plan_ms_per_task", 0, 1000 * plan_s / len(traj))]
    return db.RunResult(metrics=metrics, artifacts=ctx.record(problems, traj, scores))


def train_and_evaluate(ctx: RunContext) -> db.RunResult:
    """Train the run's network on its planner's teacher set (or reuse the identical
    training of another run), then drive the body with it on ``evaluation.n`` novel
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
    net = scored_network(
        spec, body, task, run_dir=ctx.checkpoints, planner=ctx.parts.planner, builder=ctx.parts.architecture
    )
    model, training_metrics = net.model, net.training
    weights = save_weights(ctx.out_dir / "weights.pt", model, {"run": spec.key, "config": spec.resolved()})
    problems = evaluation_problems(spec, body, task)
    reference = planner_reference(spec, body, task, problems)
    budget = step_budget(spec, reference)
    k = min(spec.evaluation.record, spec.evaluation.n)

    def roll_out(strict: bool) -> Evaluation:
        """Every evaluation problem driven and scored, chained or not, loose or strict."""
        return score_network(net, problems, budget=budget, strict=strict, keep_hidden=0 if strict else k)

    t0 = time.perf_counter()
    ev = roll_out(strict=False)
    eval_s = time.perf_counter() - t0
    metrics = outcome_metrics(ev.scores, ev.finals, ev.steps, task.goal_postures(body, problems)) + training_metrics
    metrics += path_metrics(reference, ev.scores, ev.steps)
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


def execute(job: Job) -> Outcome:
    """Run one job, catching its failure so the study goes on (picklable for pools)."""
    started = datetime.now(timezone.utc)
    try:
        if job.spec.planner is None:
            raise ValueError("this run names no planner: nothing to evaluate")
        check_writable(job.out_dir)
        ctx = RunContext(job.spec, resolve(job.spec), job.out_dir, job.run_dir)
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


def run_study(
    study: Study, db_url: str, artifacts: Path = DEFAULT_ARTIFACTS, rebuild: Iterable[str] = ()
) -> dict[str, int]:
    """Execute every unfinished run of ``study`` not claimed by another live driver;
    returns counts by status (``elsewhere``: runs another driver computes; ``rebuilt``:
    of the finished, those rebuilt). ``rebuild``: keys of runs computed again although
    finished (:func:`rebuild_keys`; see :func:`_rebuild_refused`)."""
    engine = db.connect(db_url)
    try:
        return _run_all(study, engine, artifacts, frozenset(rebuild))
    except DBAPIError as error:  # a write that failed otherwise (an I/O error): one line, not a traceback
        said = (str(error.orig).strip().splitlines() or [type(error.orig).__name__])[0]
        raise db.DatabaseError(f"a database write failed: {said}", exit_code=1) from None
    finally:
        engine.dispose()  # closes SQLite's last connection now: its WAL is checkpointed here


def _run_all(study: Study, engine: Any, artifacts: Path, rebuild: frozenset[str] = frozenset()) -> dict[str, int]:
    """Claim, execute and record the study's runs on ``engine``, then run its probes."""
    db.register_study(engine, study)
    done = db.finished_keys(engine, study.name) - rebuild
    owner = db.driver_id()
    counts = {"skipped": len(done & {s.key for s in study.runs}), "finished": 0, "failed": 0, "elsewhere": 0}
    counts["rebuilt"] = 0
    executor = registry().get("executor", study.executor.name).build(study.executor.params)

    def claimed() -> Iterator[Job]:  # lazily: executors ask for a run when a worker is free
        for spec in trainings_first(study.runs):
            again = spec.key in rebuild
            attempt = (
                None
                if spec.key in done
                else db.claim_run(engine, study, spec, owner, stale_after_s=STALE_AFTER_S, rebuild=again)
            )
            if attempt is not None:
                job = Job(spec, run_folder(artifacts, study.name, spec.key), attempt, rebuild=again)
                _clear_other_attempts(job)
                yield job
            elif spec.key not in done:
                counts["elsewhere"] += 1

    with _heartbeat(engine, owner):
        try:
            for job, out in executor.map(execute, claimed()):
                status = _commit(engine, study, owner, job, out)
                counts[status] += 1
                counts["rebuilt"] += job.rebuild and status == "finished"
        except BaseException as stopped:  # the error that stops the driver is the one it reports
            _release_quietly(engine, owner, 5.0 if isinstance(stopped, db.DatabaseFull) else 30.0)
            raise
        db.release_claims(engine, owner)
    from callosum.framework.probes.run import run_probes  # after the runs: probes read the networks they saved

    counts |= run_probes(study, engine, executor, artifacts, say=lambda m: console.print(m, markup=False))
    return counts


def trainings_first(runs: Iterable[RunSpec]) -> list[RunSpec]:
    """``runs`` with every run that shares an earlier run's network (the dual task's second
    half, a lesion) moved behind all the others, each group in study order. Why: a run
    whose network another worker is training waits on the cache's lock, so two such runs
    side by side leave a worker idle for a whole training."""
    seen: set[str] = set()
    first: list[RunSpec] = []
    later: list[RunSpec] = []
    for spec in runs:
        if spec.architecture is None:
            first.append(spec)
            continue
        identity = content_key(network_meta(spec))
        (later if identity in seen else first).append(spec)
        seen.add(identity)
    return first + later


def _commit(engine: Any, study: Study, owner: str, job: Job, out: Any) -> str:
    """Record one outcome as the claim's owner; returns the count it adds to."""
    if isinstance(out, BaseException):  # the worker itself died
        now = datetime.now(timezone.utc)
        out = Outcome(None, f"{type(out).__name__}: {out}", now, now)
    refused = _rebuild_refused(engine, study, job.spec.key, out) if job.rebuild else None
    if refused is not None:  # the recorded result stays as it was, and so do its artifacts
        db.drop_claim(engine, study, job.spec.key, owner)
        shutil.rmtree(job.out_dir, ignore_errors=True)
        console.print(f"run {job.spec.key} {job.spec.label or ''}: [red]not rebuilt[/red]")
        console.print(refused, style="red", markup=False)
        return "failed"
    try:
        db.record_run(
            engine,
            study,
            job.spec,
            result=out.result,
            error=out.error,
            started_at=out.started_at,
            finished_at=out.finished_at,
            owner=owner,
            place=job.run_dir,
            replace=job.rebuild,
        )
    except db.ClaimLost as lost:
        console.print(f"run {job.spec.key} {job.spec.label or ''}: not recorded ({lost})", markup=False)
        return "elsewhere"
    except db.DatabaseFull as full:  # no run can be recorded now: stop, in one line
        what = _record_failed(engine, study, owner, job, out, full)
        raise db.DatabaseFull(
            full.cause, f"run {job.spec.key[:8]} {what}, its artifacts removed; free space and run the study again"
        ) from None
    finally:
        shutil.rmtree(job.out_dir, ignore_errors=True)
    _report(job.spec, out, "rebuilt" if job.rebuild else "finished")
    return "failed" if out.error else "finished"


# metrics that time the work or size its files: a faithful rebuild need not repeat them
UNREPEATABLE = {
    "train_seconds",
    "samples_per_s",
    "evaluation_seconds",
    "rollouts_per_s",
    "plan_ms_per_task",
    "weights_bytes",  # weights written before issue 33 named their archive after a temporary file
}


def rebuild_keys(study: Study, runs: Iterable[str]) -> set[str]:
    """The keys of the study's runs named by ``runs`` (keys or unique prefixes, as
    ``--rebuild`` takes them); ValueError naming the first that matches none or several."""
    keys = list(dict.fromkeys(spec.key for spec in study.runs))
    found = set()
    for prefix in runs:
        matches = [k for k in keys if k.startswith(prefix)] if prefix else []
        if len(matches) != 1:
            some = f": {', '.join(k[:12] for k in matches[:5])}" if matches else ""
            raise ValueError(f"--rebuild {prefix!r}: {len(matches)} runs of study {study.name!r} match{some}")
        found.add(matches[0])
    return found


def _rebuild_refused(engine: Any, study: Study, key: str, out: Outcome) -> str | None:
    """Why the rebuilt ``out`` must not replace run ``key``'s recorded result (None: it
    may): it failed, or a metric differs from the recorded one (all but
    :data:`UNREPEATABLE`), bit for bit. A run not finished before is recorded as usual."""
    if out.error is not None or out.result is None:
        last = (out.error or "no result").rstrip().splitlines()[-1]
        return f"the rebuild failed ({last}); the recorded result is kept"
    recorded = db.finished_metrics(engine, study.name, key)
    if recorded is None:
        return None

    def table(metrics: Iterable[Any]) -> dict[tuple[str, int], float]:
        return {(str(n), int(s)): float(v) for n, s, v in metrics if n not in UNREPEATABLE}

    old, new = table(recorded), table(out.result.metrics)
    for name, step in sorted(old.keys() | new.keys()):
        a, b = old.get((name, step)), new.get((name, step))
        if a is None or b is None or not (a == b or (a != a and b != b)):  # NaN equals NaN here
            return (
                f"the rebuild differs from the recorded result (metric {name!r} step {step}: {b} rebuilt, "
                f"{a} recorded), so the recorded result is kept; a network trained elsewhere (another "
                "machine, another torch) is rebuilt bit-identically only from its cache entry"
            )
    return None


def _record_failed(engine: Any, study: Study, owner: str, job: Job, out: Outcome, full: db.DatabaseFull) -> str:
    """After a run's result found the database's disk full: record the run failed, without
    its artifacts (a smaller write the disk may still take; its claim ends with it), so
    that no file is in place without its row. Says what became of the run."""
    try:
        db.record_run(
            engine,
            study,
            job.spec,
            result=None,
            error=f"not recorded: the database's disk was full ({full.cause})",
            started_at=out.started_at,
            finished_at=out.finished_at,
            owner=owner,
            deadline_s=5.0,
        )
    except (db.DatabaseError, db.ClaimLost, ValueError, SQLAlchemyError):
        return "is not recorded (its claim ends with this driver)"
    return "is recorded failed"


def _release_quietly(engine: Any, owner: str, deadline_s: float) -> None:
    """Release this driver's claims as it stops on an error; where the database cannot
    take even that, the claims end with this process (on this host they are taken over
    at once, elsewhere once stale) and the error that stopped the driver is reported."""
    try:
        db.release_claims(engine, owner, deadline_s=deadline_s)
    except (db.DatabaseError, SQLAlchemyError):
        pass


def _clear_other_attempts(job: Job) -> None:
    """Remove what earlier attempts (dead or displaced drivers) left of this run."""
    for stale in job.run_dir.glob("attempt-*"):
        if stale != job.out_dir:
            shutil.rmtree(stale, ignore_errors=True)


class _heartbeat:
    """Refresh this driver's claims every ``HEARTBEAT_S`` in a background thread."""

    def __init__(self, engine: Any, owner: str) -> None:
        self.engine, self.owner, self.stop = engine, owner, threading.Event()
        self.thread = threading.Thread(target=self._beat, name="callosum-heartbeat", daemon=True)

    def _beat(self) -> None:
        wait, failing = HEARTBEAT_S, False
        while not self.stop.wait(wait):
            try:
                db.heartbeat(self.engine, self.owner)
            except Exception as exc:  # retried within a second: it lands as soon as a lock is released
                if not failing:
                    said = str(getattr(exc, "orig", None) or exc).strip().splitlines() or [type(exc).__name__]
                    console.print(f"heartbeat failed ({said[0]}); retrying", style="yellow", markup=False)
                wait, failing = min(HEARTBEAT_S, 1.0), True
            else:
                wait, failing = HEARTBEAT_S, False

    def __enter__(self) -> "_heartbeat":
        self.thread.start()
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.stop.set()
        self.thread.join()


def _report(spec: RunSpec, out: Outcome, done: str = "finished") -> None:
    status = "[red]failed[/red]" if out.error else f"[green]{done}[/green]"
    console.print(f"run {spec.key} {spec.label or ''}: {status}")
    if out.error:
        console.print(out.error.rstrip().splitlines()[-1], style="red", markup=False)

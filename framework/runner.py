"""Running a study: expand to runs, skip finished ones, execute, write one transaction each.

Each run is claimed in the database first, so concurrent drivers of one study share its
runs instead of racing; a claim lives as long as its driver's heartbeat. A run (computed by
:mod:`.worker`, wherever the study's executor puts it) writes its artifacts in a folder
of its own attempt; the driver moves them into the run's folder when it records the
run, so a second driver never replaces files the first one recorded.
"""

from __future__ import annotations

import shutil
import threading
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Iterator

from sqlalchemy.exc import DBAPIError, SQLAlchemyError

from callosum.framework.learn.ensemble_runs import ensemble_key, row_key, seed_rows
from callosum.framework.learn.trained import network_meta
from callosum.framework.plugins import registry
from callosum.framework.progress import console
from callosum.framework.store import db
from callosum.framework.store.cache import content_key
from callosum.framework.store.db import DEFAULT_ARTIFACTS
from callosum.framework.study import RunSpec, Study
from callosum.framework.study.names import run_folder
from callosum.framework.worker import Job, Outcome, execute

Rows = dict[str, tuple[RunSpec, ...]]  # run key -> the runs of its seed ensemble (seed_rows)

HEARTBEAT_S = 10.0  # a driver refreshes its claims this often...
STALE_AFTER_S = 60.0  # ...and one silent this long (locks aside) is taken over; on this host, once its driver dies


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

    rows = seed_rows([spec for spec in study.runs if spec.key not in done], study.ensemble_seeds)

    queue = RunQueue(study.runs, rows)

    def claimed() -> Iterator[Job]:  # lazily: executors ask for a run when a worker is free
        while (spec := queue.take()) is not None:
            again = spec.key in rebuild
            attempt = (
                None
                if spec.key in done
                else db.claim_run(engine, study, spec, owner, stale_after_s=STALE_AFTER_S, rebuild=again)
            )
            if attempt is not None:
                folder = run_folder(artifacts, study.name, spec.key)
                job = Job(spec, folder, attempt, rebuild=again, row=rows.get(spec.key, ()), device=study.device)
                _clear_other_attempts(job)
                queue.started(spec)
                yield job
            elif spec.key not in done:
                counts["elsewhere"] += 1

    with _heartbeat(engine, owner):
        try:
            for job, out in executor.map(execute, claimed()):
                status = _commit(engine, study, owner, job, out)
                queue.ended(job.spec)
                counts[status] += 1
                counts["rebuilt"] += job.rebuild and status == "finished"
        except BaseException as stopped:  # the error that stops the driver is the one it reports
            _release_quietly(engine, owner, 5.0 if isinstance(stopped, db.DatabaseFull) else 30.0)
            raise
        db.release_claims(engine, owner)
    from callosum.framework.probes.run import run_probes  # after the runs: probes read the networks they saved

    counts |= run_probes(study, engine, executor, artifacts, say=lambda m: console.print(m, markup=False))
    return counts


def trainings_first(runs: Iterable[RunSpec], rows: Rows | None = None) -> list[RunSpec]:
    """``runs`` in the order a free worker should take them: the runs that train a
    network, then those that train none (planner runs), then every run that shares an
    earlier run's network (the dual task's second half, a lesion) or its seed ensemble
    (another seed of its ensemble, ``rows`` as
    :func:`~callosum.framework.learn.ensemble_runs.seed_rows` gives them), each group in
    study order. Why: a run whose network another worker is training waits on the
    cache's lock, so two such runs side by side leave a worker idle for a whole
    training; and the longest work goes first, so that no worker is left alone with a
    training at the end. A row cut in parts (``ensemble_seeds``) puts each row's first
    part first, then each row's second, and so on: two parts of one row side by side
    would both want its teacher set, and one worker would wait while the other plans it."""
    rows = rows or {}
    seen: set[str] = set()
    trainings: list[tuple[int, RunSpec]] = []
    planners: list[RunSpec] = []
    later: list[RunSpec] = []
    parts: dict[str, int] = {}  # row key -> its parts met so far
    for spec in runs:
        identities = network_identities(spec, rows)
        if identities & seen:
            later.append(spec)
        elif not identities:
            planners.append(spec)
        else:
            row = row_key(spec)
            parts[row] = parts.get(row, 0) + 1
            trainings.append((parts[row] - 1, spec))
        seen |= identities
    return [spec for _, spec in sorted(trainings, key=lambda pair: pair[0])] + planners + later


def network_identities(spec: RunSpec, rows: Rows | None = None) -> set[str]:
    """What a run shares with the runs that wait on its training: its network's cache
    key and its seed ensemble's (its row's when ``rows`` gives it none; none for a
    planner run)."""
    if spec.architecture is None:
        return set()
    row = (rows or {}).get(spec.key)
    return {content_key(network_meta(spec)), "row-" + (ensemble_key(row) if row else row_key(spec))}


class RunQueue:
    """The order the driver hands runs to free workers: :func:`trainings_first`'s, except
    that a run sharing a network or a seed row with a job still in flight waits behind
    the runs that share none. Why: when one row's ensemble finishes before another's,
    its worker goes on to that row's other seeds (ready in the cache) instead of taking
    a seed of the row still training and waiting on its lock; a waiting run is handed
    out only when nothing else is left."""

    def __init__(self, runs: Iterable[RunSpec], rows: Rows | None = None) -> None:
        self.todo = trainings_first(runs, rows)
        self.identities = {spec.key: network_identities(spec, rows) for spec in self.todo}
        self.busy: dict[str, int] = {}  # identity -> jobs in flight holding it

    def take(self) -> RunSpec | None:
        """The next run (None: none left)."""
        if not self.todo:
            return None
        at = next((i for i, spec in enumerate(self.todo) if not self.identities[spec.key] & self.busy.keys()), 0)
        return self.todo.pop(at)

    def started(self, spec: RunSpec) -> None:
        for identity in self.identities[spec.key]:
            self.busy[identity] = self.busy.get(identity, 0) + 1

    def ended(self, spec: RunSpec) -> None:
        for identity in self.identities[spec.key]:
            left = self.busy.get(identity, 0) - 1
            if left > 0:
                self.busy[identity] = left
            else:
                self.busy.pop(identity, None)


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

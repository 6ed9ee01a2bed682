"""Claims: a driver claims a run before computing it (:func:`claim_run`): the run's row says
``running`` and a claim row names the driver and when it last said it was alive
(:func:`heartbeat`), so a second driver on the same database skips it, and takes it
over once the claim is stale (its driver died: on this host, its process is gone;
elsewhere, its heartbeat stopped, not counting time the database was locked,
:func:`_dead`)."""

from __future__ import annotations

import os
import uuid
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, cast

from sqlalchemy import Engine, select, update
from sqlalchemy.engine import CursorResult
from sqlalchemy.orm import Session

from callosum.framework.store.recording import run_row
from callosum.framework.store.retry import LockWatch, lock_watch, retrying
from callosum.framework.store.schema import ClaimRow, RunRow, StudyRow
from callosum.framework.study.spec import RunSpec, Study


def driver_id() -> str:
    """This driver's name in claims: host, process, a random part and, where ``/proc``
    tells it, when the process started (a pid reused later names another process)."""
    started = process_stat(os.getpid())
    return f"{os.uname().nodename}:{os.getpid()}:{uuid.uuid4().hex[:8]}" + (f":{started[1]}" if started else "")


_LIVE_HERE: set[str] = set()  # owners this process claimed runs for and has not released


def claim_run(
    engine: Engine, study: Study, spec: RunSpec, owner: str, *, stale_after_s: float, rebuild: bool = False
) -> str | None:
    """Claim ``spec`` for driver ``owner`` and return the attempt's name, or None when the
    run is finished or claimed by another driver that sent a heartbeat within
    ``stale_after_s``. A failed or stale run is taken over: its row is replaced by one
    saying ``running``. With ``rebuild`` a finished run is claimed too and its row stays
    as it is until :func:`record_run` (``replace``) commits the rebuilt one. The study
    must be registered (:func:`register_study`)."""

    def claim() -> str | None:
        with Session(engine) as session, session.begin():
            study_id = session.scalar(select(StudyRow.id).where(StudyRow.name == study.name))
            if study_id is None:
                raise ValueError(f"study {study.name!r} is not registered")
            run = session.scalar(
                select(RunRow).where(RunRow.study_id == study_id, RunRow.key == spec.key).with_for_update()
            )
            if run is not None and run.status == "finished" and not rebuild:
                return None
            now = datetime.now(timezone.utc)
            claim = session.get(ClaimRow, (study_id, spec.key), with_for_update=True)
            if claim is not None and claim.owner != owner and not _dead(claim, now, stale_after_s, watch):
                return None
            if run is not None and run.status != "finished":
                session.delete(run)
                session.flush()
            if run is None or run.status != "finished":  # a rebuilt run's finished row stays until replaced
                session.add(run_row(study_id, spec, status="running", started_at=now))
            attempt = uuid.uuid4().hex[:12]
            if claim is None:
                session.add(ClaimRow(study_id=study_id, key=spec.key, owner=owner, attempt=attempt, heartbeat_at=now))
            else:
                claim.owner, claim.attempt, claim.heartbeat_at = owner, attempt, now
            return attempt

    watch = lock_watch(engine)
    with watch.write():  # its own wait for the lock counts as the database locked
        attempt = retrying(claim)
    if attempt is not None:
        _LIVE_HERE.add(owner)
    return attempt


def _dead(claim: ClaimRow, now: datetime, stale_after_s: float, watch: LockWatch | None = None) -> bool:
    """Has the claim's driver stopped? A driver on this host is asked directly: a process
    gone (a ``kill -9``) or another one under its pid is dead at once, a live one is not,
    however old its heartbeat (a lock may have kept it from beating; it beats once the
    lock is released). A driver elsewhere is dead once its heartbeat is ``stale_after_s``
    old, not counting the time this process found the database locked since (``watch``,
    :class:`LockWatch`): that lock blocked its heartbeat too."""
    host, pid, _, started, *_ = claim.owner.split(":") + ["", "", ""]  # host:pid:token[:start]
    if host == os.uname().nodename and pid.isdigit():
        if int(pid) == os.getpid():
            return claim.owner not in _LIVE_HERE
        return not process_alive(int(pid), started)
    beat = _aware(claim.heartbeat_at)
    locked = watch.locked(beat.timestamp(), now.timestamp()) if watch is not None else 0.0
    return (now - beat).total_seconds() - locked >= stale_after_s


def _aware(moment: datetime) -> datetime:
    """SQLite hands back naive datetimes; they were written in UTC."""
    return moment if moment.tzinfo else moment.replace(tzinfo=timezone.utc)


def process_alive(pid: int, started: str = "") -> bool:
    """Is process ``pid`` running (not a zombie), and the one that started at ``started``
    (ticks since boot, as :func:`driver_id` wrote it) where that is known?"""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        pass
    stat = process_stat(pid)
    if stat is None:
        return True
    state, start = stat
    return state != "Z" and (not started or start == started)


def process_stat(pid: int) -> tuple[str, str] | None:
    """A process's state letter and start time (``/proc/PID/stat``); None without ``/proc``."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (fields[0], fields[19]) if len(fields) > 19 else None


def heartbeat(engine: Engine, owner: str) -> int:
    """Say that ``owner`` is alive: refresh every claim it holds; returns how many. Not
    retried here (the driver's heartbeat thread tries again soon); a lock met is noted
    (:class:`LockWatch`)."""
    with lock_watch(engine).write(), Session(engine) as session, session.begin():
        now = datetime.now(timezone.utc)
        # an UPDATE's result is a CursorResult (with rowcount); Session.execute is typed Result
        result = session.execute(update(ClaimRow).where(ClaimRow.owner == owner).values(heartbeat_at=now))
        return cast("CursorResult[Any]", result).rowcount


def release_claims(engine: Engine, owner: str, *, deadline_s: float = 30.0) -> None:
    """Give up ``owner``'s claims (an interrupted driver): their runs, never recorded, are
    removed, so the next driver starts them at once instead of waiting for staleness.
    Whether or not that write succeeds, ``owner`` is no longer live in this process."""

    def release() -> None:
        with Session(engine) as session, session.begin():
            for claim in session.scalars(select(ClaimRow).where(ClaimRow.owner == owner)).all():
                run = session.scalar(
                    select(RunRow).where(
                        RunRow.study_id == claim.study_id, RunRow.key == claim.key, RunRow.status == "running"
                    )
                )
                if run is not None:
                    session.delete(run)  # with its params (an ORM cascade)
                session.delete(claim)

    try:
        with lock_watch(engine).write():
            retrying(release, deadline_s=deadline_s)
    finally:
        _LIVE_HERE.discard(owner)


def drop_claim(engine: Engine, study: Study, key: str, owner: str) -> None:
    """End ``owner``'s claim on run ``key`` without recording anything (a rebuild that
    failed or disagreed): a ``running`` row of it goes, a finished one stays as it was."""

    def drop() -> None:
        with Session(engine) as session, session.begin():
            study_id = session.scalar(select(StudyRow.id).where(StudyRow.name == study.name))
            claim = session.get(ClaimRow, (study_id, key), with_for_update=True)
            if claim is None or claim.owner != owner:
                return
            run = session.scalar(
                select(RunRow).where(RunRow.study_id == study_id, RunRow.key == key, RunRow.status == "running")
            )
            if run is not None:
                session.delete(run)
            session.delete(claim)

    retrying(drop, deadline_s=30.0)

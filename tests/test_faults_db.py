"""Database faults (issue 33): a read-only database reads its pending ``-wal``; a full
disk under the database stops a driver in one line with nothing half-recorded, and a
rerun finishes the study; a lock held past the stale-claim limit takes over no live
driver's claim and throws no computed result away."""

from __future__ import annotations

import os
import re
import shutil
import sqlite3
import subprocess
import threading
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest
from sqlalchemy import event, select, update
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.store import claims, db, engines, results, retry
from helpers import outcome_lines
from test_db import T0, T1, make_study

STUDY = """\
name = "full"
executor = { name = "local", workers = 1 }
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "straight-line" }
evaluation = { n = 30, record = 2 }
[[runs]]
label = "line"
[sweep]
"seed" = [1, 2]
"""


def _record(engine, study, spec, artifacts=()) -> None:
    db.record_run(
        engine,
        study,
        spec,
        result=db.RunResult([("x", 0, 1.0)], list(artifacts)),
        error=None,
        started_at=T0,
        finished_at=T1,
    )


def _media(tmp_path: Path, *, shm: bool) -> tuple[Path, Path]:
    """A database whose second run is only in its ``-wal`` (a writer still had it open),
    copied as it was onto "media" (with or without the ``-shm``); returns (the copy's
    folder, the original's)."""
    source, media = tmp_path / "source", tmp_path / "media"
    source.mkdir()
    media.mkdir()
    url = f"sqlite:///{source / 'results.db'}"
    study = make_study()
    first = db.connect(url)
    _record(first, study, study.runs[0])
    first.dispose()  # the first run is checkpointed into the file
    (source / "weights.bin").write_bytes(b"weights of the second run")
    writer = db.connect(url)
    _record(writer, study, study.runs[1], [("weights", source / "weights.bin")])
    names = ["results.db", "results.db-wal", "weights.bin"] + (["results.db-shm"] if shm else [])
    assert (source / "results.db-wal").stat().st_size > 32  # the second run is in the -wal only
    for name in names:
        shutil.copyfile(source / name, media / name)
    writer.dispose()
    return media, source


@pytest.fixture
def read_only_media(monkeypatch):
    """Tests run as root, which writes any file: the media is made read-only where the
    store asks (its file system), so the store takes the read-only path."""
    monkeypatch.setattr(engines, "_read_only_fs", lambda path: Path(path).parent.name == "media")


def test_a_read_only_database_reads_what_its_wal_holds(tmp_path, read_only_media) -> None:
    media, _ = _media(tmp_path, shm=True)
    before = {name: (media / name).read_bytes() for name in ("results.db", "results.db-wal")}
    url = f"sqlite:///{media / 'results.db'}"
    assert sorted(results.runs("s", db=url).status) == ["finished", "finished"]  # not just the first
    assert results.studies(url).finished.tolist() == [2]
    listing = CliRunner().invoke(app, ["results", "s", "--db", url, "--runs"])
    assert listing.exit_code == 0 and listing.output.count("│ a ") == 2, listing.output
    assert {name: (media / name).read_bytes() for name in before} == before  # nothing written


def test_a_wal_sqlite_cannot_read_in_place_is_read_from_a_copy(tmp_path, read_only_media, monkeypatch) -> None:
    media, _ = _media(tmp_path, shm=False)
    monkeypatch.setattr(engines, "_reads_in_place", lambda path: False)  # no -shm, and none can be made there
    url = f"sqlite:///{media / 'results.db'}"
    copies = len(engines._COPIES)
    assert sorted(results.runs("s", db=url).status) == ["finished", "finished"]
    key = make_study().runs[1].key
    assert results.artifact(key, "weights", db=url) == media / "weights.bin"  # the database's folder, checksum verified
    assert len(engines._COPIES) == copies + 1  # copied once, read from the copy by every reader
    assert sorted(p.name for p in media.iterdir()) == ["results.db", "results.db-wal", "weights.bin"]


def test_a_wal_that_cannot_be_read_or_copied_is_refused_in_one_line(tmp_path, read_only_media, monkeypatch) -> None:
    media, _ = _media(tmp_path, shm=False)
    monkeypatch.setattr(engines, "_reads_in_place", lambda path: False)
    monkeypatch.setattr(engines, "_COPIES", {})

    def no_room(src, dst, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(engines.shutil, "copyfile", no_room)
    result = CliRunner().invoke(app, ["results", "--db", f"sqlite:///{media / 'results.db'}"])
    lines = result.output.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1, result.output
    assert "its -wal holds transactions that SQLite cannot read where they are" in lines[0]
    assert "No space left on device" in lines[0] and "copy results.db with results.db-wal" in lines[0]


@pytest.mark.parametrize("shm", [True, False], ids=["with-shm", "without-shm"])
def test_a_database_with_its_wal_on_a_read_only_file_system(tmp_path, shm) -> None:
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    media, _ = _media(tmp_path, shm=shm)
    mount = tmp_path / "ro"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mount)]).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        for path in media.iterdir():
            shutil.copyfile(path, mount / path.name)
        assert subprocess.run(["mount", "-o", "remount,ro", str(mount)]).returncode == 0
        url = f"sqlite:///{mount / 'results.db'}"
        assert sorted(results.runs("s", db=url).status) == ["finished", "finished"]
        assert results.artifact(make_study().runs[1].key, "weights", db=url) == mount / "weights.bin"
    finally:
        subprocess.run(["umount", "-l", str(mount)])


# -- a full disk under the database --------------------------------------------------


def _fill(engine, statements: tuple[str, ...], full: dict[str, bool]) -> None:
    """SQLite's "database or disk is full" for these statements while ``full["on"]``."""

    def execute(cursor, statement, parameters, context):
        if full["on"] and statement.lstrip().upper().startswith(statements):
            raise sqlite3.OperationalError("database or disk is full")

    event.listen(engine, "do_execute", execute)
    event.listen(engine, "do_executemany", execute)


def test_a_full_disk_puts_a_runs_files_back_and_keeps_what_they_replaced(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(retry, "FULL_RETRY_S", 0.2)
    engine = db.connect(f"sqlite:///{tmp_path / 'results.db'}")
    study = make_study()
    spec = study.runs[0]
    db.register_study(engine, study)
    attempt = db.claim_run(engine, study, spec, "A", stale_after_s=60)
    place = tmp_path / "run"
    (place / attempt).mkdir(parents=True)
    (place / attempt / "rollouts.rrd").write_bytes(b"new")
    (place / "rollouts.rrd").write_bytes(b"there before")
    full = {"on": True}
    _fill(engine, ("INSERT INTO METRICS", "INSERT INTO ARTIFACTS"), full)
    result = db.RunResult([("x", 0, 1.0)], [("rollouts", place / attempt / "rollouts.rrd")])

    def record() -> int:
        return db.record_run(
            engine, study, spec, result=result, error=None, started_at=T0, finished_at=T1, owner="A", place=place
        )

    with pytest.raises(db.DatabaseFull, match=r"the database's disk is full \(database or disk is full; retried"):
        record()
    assert (place / attempt / "rollouts.rrd").read_bytes() == b"new"  # back in its attempt's folder
    assert (place / "rollouts.rrd").read_bytes() == b"there before"
    assert sorted(p.name for p in place.iterdir()) == [attempt, "rollouts.rrd"]
    with Session(engine) as session:
        assert session.scalar(select(db.RunRow.status)) == "running"
        assert [c.owner for c in session.scalars(select(db.ClaimRow))] == ["A"]
    full["on"] = False  # space freed
    record()
    assert (place / "rollouts.rrd").read_bytes() == b"new" and sorted(p.name for p in place.iterdir()) == [
        attempt,
        "rollouts.rrd",
    ]
    assert db.finished_keys(engine, "s") == {spec.key}
    engine.dispose()


@pytest.fixture
def full_disk(monkeypatch):
    """Every engine the driver opens meets a full disk (on the statements named) once the
    first run is recorded, or from the start."""
    monkeypatch.setattr(retry, "FULL_RETRY_S", 1.0)
    state = {"on": False, "when": "never", "statements": ()}
    connect, record = db.connect, db.record_run

    def connecting(*args, **kwargs):
        engine = connect(*args, **kwargs)
        if kwargs.get("write", True):
            _fill(engine, state["statements"], state)
        return engine

    def recording(*args, **kwargs):
        state["on"] = state["on"] or state["when"] == "recording"
        return record(*args, **kwargs)

    monkeypatch.setattr(db, "connect", connecting)
    monkeypatch.setattr(db, "record_run", recording)
    return state


def _lines(output: str) -> tuple[list[str], list[str]]:
    """(the lines that say the database is full and is retried, all other lines)."""
    lines = outcome_lines(output)  # without the progress lines (stages)
    notes = [line for line in lines if line.startswith("database full (")]
    return notes, [line for line in lines if line not in notes]


def test_a_full_database_disk_stops_the_driver_in_one_line_and_a_rerun_finishes(
    tmp_path, monkeypatch, full_disk
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "full.toml").write_text(STUDY)
    full_disk.update(when="recording", statements=("INSERT INTO METRICS", "INSERT INTO ARTIFACTS"))
    result = CliRunner().invoke(app, ["run", "full.toml"])
    notes, others = _lines(result.output)
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    assert len(notes) <= 1 and len(others) == 1, result.output  # a note that it retries, then one line
    assert others[0].startswith("--db sqlite:///results.db: the database's disk is full (database or disk is full")
    assert "is recorded failed, its artifacts removed; free space and run the study again" in others[0]

    runs = results.runs("full", db="sqlite:///results.db")
    assert list(runs.status) == ["failed"]  # the second run was never started
    assert "the database's disk was full" in runs.error.iloc[0]
    engine = db.connect("sqlite:///results.db")
    with Session(engine) as session:
        assert session.scalar(select(db.ClaimRow)) is None  # released
        assert session.scalar(select(db.ArtifactRow)) is None
    engine.dispose()
    assert not [p for p in (tmp_path / "runs").rglob("*") if p.is_file()]  # no file without its row

    full_disk.update(on=False, when="never")  # space freed
    again = CliRunner().invoke(app, ["run", "full.toml"])
    assert again.exit_code == 0 and "study 'full': 2 finished, 0 failed" in again.output, again.output
    runs = results.runs("full", db="sqlite:///results.db")
    assert list(runs.status) == ["finished", "finished"]
    for key in runs.run:
        assert results.artifact(key, "rollouts", db="sqlite:///results.db").is_file()


def test_a_database_disk_full_from_the_start_is_one_line(tmp_path, monkeypatch, full_disk) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "full.toml").write_text(STUDY)
    full_disk.update(on=True, when="always", statements=("INSERT", "UPDATE", "DELETE"))
    result = CliRunner().invoke(app, ["run", "full.toml"])
    notes, others = _lines(result.output)
    assert result.exit_code == 1 and "Traceback" not in result.output and len(others) == 1, result.output
    assert re.search(
        r"disk is full \(database or disk is full; retried for \d+ s\); free space and run again$", others[0]
    )


# -- a lock held past the stale-claim limit ------------------------------------------


def _age_claims(engine, seconds: float) -> None:
    with Session(engine) as session, session.begin():
        old = datetime.now(timezone.utc) - timedelta(seconds=seconds)
        session.execute(update(db.ClaimRow).values(heartbeat_at=old))


def test_a_live_driver_on_this_host_keeps_its_claim_however_old_its_heartbeat(tmp_path) -> None:
    engine = db.connect(f"sqlite:///{tmp_path / 'results.db'}")
    study = make_study()
    db.register_study(engine, study)
    host = os.uname().nodename
    driver = subprocess.Popen(["sleep", "60"])  # a live driver whose heartbeat a lock blocks
    try:
        started = claims.process_stat(driver.pid)
        owner = f"{host}:{driver.pid}:live" + (f":{started[1]}" if started else "")
        assert db.claim_run(engine, study, study.runs[0], owner, stale_after_s=60)
        reused = f"{host}:{driver.pid}:gone:1"  # its pid since taken by another process
        assert db.claim_run(engine, study, study.runs[1], reused, stale_after_s=60)
        _age_claims(engine, 120)
        assert db.claim_run(engine, study, study.runs[0], "B", stale_after_s=60) is None
        if started:
            assert db.claim_run(engine, study, study.runs[1], "B", stale_after_s=60)
    finally:
        driver.kill()
        driver.wait()
    assert db.claim_run(engine, study, study.runs[0], "B", stale_after_s=60)  # dead: taken over at once
    engine.dispose()


def _hold_lock(url: str, seconds: float) -> threading.Timer:
    """Another client holds the database's write lock (SQLite) or locks the claims and
    runs tables (PostgreSQL) for ``seconds``."""
    holder = db.connect(url)
    connection = holder.connect()
    transaction = connection.begin()  # SQLite: BEGIN IMMEDIATE
    if connection.dialect.name == "postgresql":
        connection.exec_driver_sql("LOCK TABLE runs, run_claims IN EXCLUSIVE MODE")

    def release() -> None:
        transaction.commit()
        connection.close()
        holder.dispose()

    timer = threading.Timer(seconds, release)
    timer.start()
    return timer


def test_a_lock_held_past_the_stale_limit_does_not_make_a_claim_stale(db_url) -> None:
    engine = db.connect(db_url, busy_timeout_ms=100)
    study = make_study()
    spec = study.runs[0]
    db.register_study(engine, study)
    far = "far-host:4242:beating"  # a driver elsewhere: only its heartbeat tells
    assert db.claim_run(engine, study, spec, far, stale_after_s=2.0)
    release = _hold_lock(db_url, 2.5)  # longer than the stale limit: every heartbeat is blocked
    assert db.claim_run(engine, study, spec, "B", stale_after_s=2.0) is None  # waited out: the lock, not a death
    release.join()
    time.sleep(2.5)  # now its heartbeat has stopped while the database was free
    assert db.claim_run(engine, study, spec, "B", stale_after_s=2.0)
    engine.dispose()


def test_heartbeats_blocked_by_a_lock_do_not_count_as_stopped(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'results.db'}"
    engine = db.connect(url, busy_timeout_ms=100)
    study = make_study()
    spec = study.runs[0]
    db.register_study(engine, study)
    assert db.claim_run(engine, study, spec, "far-host:4242:beating", stale_after_s=2.0)
    _hold_lock(url, 2.5)
    failed = 0
    while True:  # this driver computes meanwhile: its own heartbeats meet the lock until it goes
        try:
            db.heartbeat(engine, "B")
            break
        except OperationalError:
            failed += 1
            time.sleep(0.2)
    assert failed >= 5
    assert db.claim_run(engine, study, spec, "B", stale_after_s=2.0) is None  # no wait now, yet not stale
    engine.dispose()


def test_a_result_recorded_meanwhile_by_another_driver_is_claim_lost_not_an_error(tmp_path) -> None:
    engine = db.connect(f"sqlite:///{tmp_path / 'results.db'}")
    study = make_study()
    spec = study.runs[0]
    db.register_study(engine, study)
    assert db.claim_run(engine, study, spec, "A", stale_after_s=60)
    _age_claims(engine, 120)
    assert db.claim_run(engine, study, spec, "B", stale_after_s=60)
    db.record_run(engine, study, spec, result=db.RunResult(), error=None, started_at=T0, finished_at=T1, owner="B")
    with pytest.raises(db.ClaimLost, match="recorded meanwhile by another driver"):
        db.record_run(engine, study, spec, result=db.RunResult(), error=None, started_at=T0, finished_at=T1, owner="A")
    engine.dispose()


def test_serve_of_a_read_only_database_shows_what_its_wal_holds(tmp_path, read_only_media) -> None:
    """Datasette's --immutable ignores a -wal: serve hands it a copy with the -wal applied."""
    from callosum.framework.store import serve

    media, _ = _media(tmp_path, shm=False)
    before = {name: (media / name).read_bytes() for name in ("results.db", "results.db-wal")}
    folder = tmp_path / "serve"
    folder.mkdir()
    args = serve.datasette_args(f"sqlite:///{media / 'results.db'}", "127.0.0.1", 8001, folder)
    served = Path(args[args.index("--immutable") + 1])
    assert served.name == "results.db" and served.parent != media
    with sqlite3.connect(f"file:{served}?mode=ro", uri=True) as connection:
        assert connection.execute("SELECT count(*) FROM runs WHERE status = 'finished'").fetchone() == (2,)
    assert {name: (media / name).read_bytes() for name in before} == before  # the original untouched

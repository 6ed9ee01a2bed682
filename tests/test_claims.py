"""Runs claimed, not raced: claims, heartbeats, takeover of stale claims, per-attempt
artifacts moved into place by the committing driver, locked databases waited out, and
two drivers on one study (SQLite and PostgreSQL)."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import threading
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from callosum.framework.store import db

from callosum.framework import runner
from callosum.framework.study import load_study
from callosum.framework.study.names import study_folder
from test_db import T0, T1, make_study

CALLOSUM = Path(sys.executable).parent / "callosum"
STUDY = """\
name = "pair"
seed = 5

[defaults]
body = {{ name = "two-arm-planar" }}
task = {{ name = "posture-to-posture" }}
planner = {{ name = "straight-line" }}
evaluation = {{ n = 30, record = 2 }}

[[runs]]
label = "line"

[sweep]
"seed" = {seeds}
"""


def _claims(engine) -> list[tuple[str, str]]:
    with Session(engine) as session:
        return [(c.key, c.owner) for c in session.scalars(select(db.ClaimRow))]


def _status(engine, key: str) -> str | None:
    with Session(engine) as session:
        return session.scalar(select(db.RunRow.status).where(db.RunRow.key == key))


def _age_claims(engine, seconds: float) -> None:
    with Session(engine) as session, session.begin():
        old = datetime.now(timezone.utc) - timedelta(seconds=seconds)
        session.execute(update(db.ClaimRow).values(heartbeat_at=old))


def test_claims_skip_live_drivers_and_take_over_stale_ones(db_url, tmp_path) -> None:
    engine = db.connect(db_url)
    study = make_study()
    spec = study.runs[0]
    db.register_study(engine, study)
    first = db.claim_run(engine, study, spec, "A", stale_after_s=60)
    assert first and _status(engine, spec.key) == "running" and _claims(engine) == [(spec.key, "A")]
    assert db.claim_run(engine, study, spec, "B", stale_after_s=60) is None  # A is alive

    _age_claims(engine, 120)  # A stopped beating: B takes over
    second = db.claim_run(engine, study, spec, "B", stale_after_s=60)
    assert second and second != first and _claims(engine) == [(spec.key, "B")]

    place = tmp_path / "run"
    for owner, attempt, payload in [("A", first, b"late"), ("B", second, b"mine")]:
        (place / attempt).mkdir(parents=True)
        (place / attempt / "rollouts.rrd").write_bytes(payload)
    late = db.RunResult([("x", 0, 1.0)], [("rollouts", place / first / "rollouts.rrd")])
    with pytest.raises(db.ClaimLost, match="taken over by B"):
        db.record_run(
            engine, study, spec, result=late, error=None, started_at=T0, finished_at=T1, owner="A", place=place
        )
    assert not (place / "rollouts.rrd").exists() and _status(engine, spec.key) == "running"

    mine = db.RunResult([("x", 0, 2.0)], [("rollouts", place / second / "rollouts.rrd")])
    db.record_run(engine, study, spec, result=mine, error=None, started_at=T0, finished_at=T1, owner="B", place=place)
    assert (place / "rollouts.rrd").read_bytes() == b"mine" and _claims(engine) == []
    with Session(engine) as session:
        (artifact,) = session.scalars(select(db.ArtifactRow))
        # stored relative to a SQLite database's folder, absolute on a server
        assert artifact.path == ("run/rollouts.rrd" if engine.dialect.name == "sqlite" else str(place / "rollouts.rrd"))
        assert artifact.sha256 == db.file_sha256(place / "rollouts.rrd")
    assert db.claim_run(engine, study, spec, "C", stale_after_s=60) is None  # finished
    engine.dispose()


def test_heartbeat_keeps_a_claim_and_release_frees_it(db_url) -> None:
    engine = db.connect(db_url)
    study = make_study()
    db.register_study(engine, study)
    for spec in study.runs:
        assert db.claim_run(engine, study, spec, "A", stale_after_s=60)
    _age_claims(engine, 120)
    assert db.heartbeat(engine, "A") == 2
    assert db.claim_run(engine, study, study.runs[0], "B", stale_after_s=60) is None
    db.release_claims(engine, "A")  # an interrupted driver: its runs are free at once
    assert _claims(engine) == [] and _status(engine, study.runs[0].key) is None
    assert db.claim_run(engine, study, study.runs[0], "B", stale_after_s=60)
    engine.dispose()


def test_a_lock_held_past_the_busy_timeout_is_waited_out(tmp_path, capsys) -> None:
    path = tmp_path / "results.db"
    engine = db.connect(f"sqlite:///{path}", busy_timeout_ms=100)
    study = make_study()
    holder = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    holder.execute("BEGIN IMMEDIATE")  # another writer holds the lock for 1.5 s
    release = threading.Timer(1.5, holder.execute, args=("COMMIT",))
    release.start()
    t0 = time.monotonic()
    db.record_run(
        engine, study, study.runs[0], result=db.RunResult([("x", 0, 1.0)]), error=None, started_at=T0, finished_at=T1
    )
    assert time.monotonic() - t0 >= 1.4
    assert "database busy (database is locked); retrying" in capsys.readouterr().err
    assert db.finished_keys(engine, "s") == {study.runs[0].key}
    release.join()
    holder.close()
    engine.dispose()


def test_a_stale_claim_is_taken_over_and_a_live_one_left_alone(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "pair.toml").write_text(STUDY.format(seeds="[1, 2]"))
    study = load_study(tmp_path / "pair.toml")
    url = f"sqlite:///{tmp_path / 'results.db'}"
    engine = db.connect(url)
    db.register_study(engine, study)
    dead, live = study.runs
    for spec in study.runs:
        db.claim_run(engine, study, spec, "dead-driver", stale_after_s=60)
    (tmp_path / "runs" / study_folder("pair") / dead.key / "attempt-leftover").mkdir(parents=True)
    with Session(engine) as session, session.begin():  # one driver died two minutes ago
        old = datetime.now(timezone.utc) - timedelta(seconds=120)
        session.execute(update(db.ClaimRow).where(db.ClaimRow.key == dead.key).values(heartbeat_at=old))
    counts = runner.run_study(study, url, tmp_path / "runs")
    assert (counts["finished"], counts["failed"], counts["elsewhere"]) == (1, 0, 1)
    assert _status(engine, dead.key) == "finished" and _status(engine, live.key) == "running"
    assert list((tmp_path / "runs" / study_folder("pair") / dead.key).iterdir()) == [
        tmp_path / "runs" / study_folder("pair") / dead.key / "rollouts.rrd"
    ]  # the dead attempt's folder is gone
    engine.dispose()


def test_two_drivers_share_one_study(db_url, tmp_path) -> None:
    seeds = list(range(6))
    (tmp_path / "pair.toml").write_text(STUDY.format(seeds=seeds))
    drivers = [
        subprocess.Popen(
            [str(CALLOSUM), "run", "pair.toml", "--db", db_url],
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for _ in range(2)
    ]
    outputs = [d.communicate(timeout=300)[0] for d in drivers]
    assert [d.returncode for d in drivers] == [0, 0], outputs
    assert all("Traceback" not in out for out in outputs), outputs
    finished = sum(int(out.rsplit("study 'pair': ", 1)[1].split(" finished")[0]) for out in outputs)
    assert finished == len(seeds), outputs  # each run computed once

    engine = db.connect(db_url)
    with Session(engine) as session:
        runs = list(session.scalars(select(db.RunRow)))
        assert sorted(r.status for r in runs) == ["finished"] * len(seeds)
        assert len({r.key for r in runs}) == len(seeds)
        per_run = session.execute(select(db.MetricRow.run_id, func.count()).group_by(db.MetricRow.run_id)).all()
        assert len({n for _, n in per_run}) == 1  # no run has duplicate metric rows
        artifacts = list(session.scalars(select(db.ArtifactRow)))
        assert len(artifacts) == len(seeds)
        for artifact in artifacts:
            assert db.file_sha256(Path(tmp_path, artifact.path)) == artifact.sha256
    assert _claims(engine) == []
    assert not list(tmp_path.glob(f"runs/{study_folder('pair')}/*/attempt-*"))
    engine.dispose()


def test_a_claim_of_a_dead_process_on_this_host_is_taken_over_at_once(db_url) -> None:
    engine = db.connect(db_url)
    study = make_study()
    db.register_study(engine, study)
    gone = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()  # a pid that no longer runs (kill -9)
    host = os.uname().nodename
    assert db.claim_run(engine, study, study.runs[0], f"{host}:{gone}:dead", stale_after_s=60)
    assert db.claim_run(engine, study, study.runs[1], f"{host}:{os.getpid()}:alive", stale_after_s=60)
    assert db.claim_run(engine, study, study.runs[0], "B", stale_after_s=60)  # its heartbeat is fresh
    assert db.claim_run(engine, study, study.runs[1], "B", stale_after_s=60) is None  # this process lives
    engine.dispose()

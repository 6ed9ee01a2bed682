"""Artifact paths are stored relative to a SQLite database's folder (absolute elsewhere),
never to the working directory: a study run from one folder reads from any other, and
revision 0004 rewrites the rows older databases stored relative to the working directory."""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import pytest
from sqlalchemy import create_engine, select, text
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.store import db, results
from callosum.framework.study.names import study_folder
from test_db import make_study

NOW = datetime(2024, 1, 1, tzinfo=timezone.utc)
STUDY = """\
name = "paths"
seed = 3
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
evaluation = { n = 6, record = 2, strict = false }
[[runs]]
label = "straight"
planner = { name = "straight-line" }
"""


def stored(engine) -> list[str]:
    with Session(engine) as session:
        return list(session.scalars(select(db.ArtifactRow.path).order_by(db.ArtifactRow.name)))


def test_paths_are_stored_against_the_database_not_the_working_directory(db_url, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    engine = db.connect(db_url)
    study = make_study()
    inside = tmp_path / "runs" / "a.bin"  # the SQLite database is tmp_path/results.db
    outside = tmp_path.parent / f"{tmp_path.name}-elsewhere" / "b.bin"
    for path in (inside, outside):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"x")
    result = db.RunResult([("x", 0, 1.0)], [("a", Path("runs/a.bin")), ("b", outside)])  # a given cwd-relative
    db.record_run(engine, study, study.runs[0], result=result, error=None, started_at=NOW, finished_at=NOW)
    if engine.dialect.name == "sqlite":
        assert stored(engine) == ["runs/a.bin", str(outside)]
    else:
        assert stored(engine) == [str(inside), str(outside)]
    monkeypatch.chdir(outside.parent)  # another working directory reads the same files
    key = study.runs[0].key
    assert results.artifacts(key, db=engine) == [inside, outside]
    assert results.artifact(key, "a", db=engine) == inside
    engine.dispose()


def test_a_study_run_in_one_folder_reads_from_another(tmp_path, monkeypatch) -> None:
    project, elsewhere = tmp_path / "project", tmp_path / "elsewhere"
    project.mkdir()
    elsewhere.mkdir()
    (project / "paths.toml").write_text(STUDY)
    monkeypatch.chdir(project)
    run = CliRunner().invoke(app, ["run", "paths.toml"])
    assert run.exit_code == 0, run.output
    url = f"sqlite:///{project / 'results.db'}"
    engine = db.connect(url, write=False)
    folder = study_folder("paths")  # built from hashes, never from the name
    assert stored(engine) == [f"runs/{folder}/{results.runs('paths', db=engine)['run'][0]}/rollouts.rrd"]
    engine.dispose()
    monkeypatch.chdir(elsewhere)
    key = results.runs("paths", db=url)["run"][0]
    (path,) = results.artifacts(key, db=url)
    assert path.is_absolute() and path.is_file() and path.is_relative_to(project / "runs")
    assert results.artifact(key, "rollouts", db=url) == path  # checksum verified from here too
    shown = CliRunner().invoke(app, ["show", key[:8], "--db", url])
    assert shown.exit_code == 0 and str(path) in shown.output
    # and a database moved with its runs/ folder still finds them
    moved = tmp_path / "moved"
    project.rename(moved)
    assert results.artifact(key, "rollouts", db=f"sqlite:///{moved / 'results.db'}").is_relative_to(moved)


def test_a_database_elsewhere_stores_absolute_paths(tmp_path, monkeypatch) -> None:
    (tmp_path / "work").mkdir()
    (tmp_path / "dbs").mkdir()
    (tmp_path / "work" / "paths.toml").write_text(STUDY)
    monkeypatch.chdir(tmp_path / "work")
    url = f"sqlite:///{tmp_path / 'dbs' / 'results.db'}"
    assert CliRunner().invoke(app, ["run", "paths.toml", "--db", url]).exit_code == 0
    engine = db.connect(url, write=False)
    (path,) = stored(engine)
    assert Path(path).is_absolute() and path.startswith(str(tmp_path / "work" / "runs"))
    engine.dispose()


# --- revision 0004: the rows written before it


def database_at_0003(url: str, rows: list[str]) -> None:
    """A database at revision 0003 with one finished run whose artifacts have these paths."""
    from alembic import command
    from alembic.config import Config

    engine = create_engine(url)
    with engine.begin() as connection:
        config = Config()
        config.set_main_option("script_location", "callosum.framework.store:migrations")
        config.attributes["connection"] = connection
        command.upgrade(config, "0003")
        connection.execute(
            text(
                "INSERT INTO studies (id, name, description, path, reference, created_at) "
                "VALUES (1, 'old', '', 'old.toml', '{}', :t)"
            ),
            {"t": NOW},
        )
        connection.execute(
            text(
                "INSERT INTO runs (id, study_id, key, label, status, seed, config) "
                "VALUES (1, 1, 'k1', 'a', 'finished', 3, '{\"seed\": 3}')"
            )
        )
        for i, path in enumerate(rows):
            connection.execute(
                text("INSERT INTO artifacts (run_id, name, path, sha256, bytes) VALUES (1, :n, :p, 'x', 1)"),
                {"n": f"a{i}", "p": path},
            )
    engine.dispose()


def test_revision_0004_rewrites_working_directory_paths(tmp_path, monkeypatch) -> None:
    pytest.importorskip("alembic")
    work, dbs = tmp_path / "work", tmp_path / "dbs"
    for f in (work / "runs/old/k1/a.pt", dbs / "runs/old/k1/b.pt", dbs / "runs/old/k1/c.pt"):
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(b"x")
    url = f"sqlite:///{dbs / 'results.db'}"
    rows = [
        "runs/old/k1/a.pt",  # made from work/: relative to it
        "runs/old/k1/b.pt",  # not under work/, but under the database's folder: read there
        "runs/old/k1/gone.pt",  # missing everywhere: the old meaning (work/), absolute
        str(dbs / "runs/old/k1/c.pt"),
    ]  # absolute, under the database's folder
    database_at_0003(url, rows)
    monkeypatch.chdir(work)
    before = results.artifacts("k1", db=url)  # a reader does not migrate: the old meaning still holds
    assert before[0] == work / "runs/old/k1/a.pt"
    db.connect(url).dispose()  # the first writer migrates, here in work/
    engine = create_engine(url)
    with engine.connect() as connection:
        assert db.schema_revision(connection) == db.REVISIONS[-1]  # 0004 and any later
    assert stored(engine) == [
        str(work / "runs/old/k1/a.pt"),
        "runs/old/k1/b.pt",
        str(work / "runs/old/k1/gone.pt"),
        str(dbs / "runs/old/k1/c.pt"),
    ]
    engine.dispose()
    monkeypatch.chdir(tmp_path)
    assert results.artifacts("k1", db=url) == [
        work / "runs/old/k1/a.pt",
        dbs / "runs/old/k1/b.pt",
        work / "runs/old/k1/gone.pt",
        dbs / "runs/old/k1/c.pt",
    ]


def test_revision_0004_keeps_paths_made_beside_the_database(tmp_path, monkeypatch) -> None:
    pytest.importorskip("alembic")
    (tmp_path / "runs/old/k1").mkdir(parents=True)
    (tmp_path / "runs/old/k1/a.pt").write_bytes(b"x")
    url = f"sqlite:///{tmp_path / 'results.db'}"
    database_at_0003(url, ["runs/old/k1/a.pt", str(tmp_path / "runs/old/k1/a.pt")])
    monkeypatch.chdir(tmp_path)  # the usual layout: the database and runs/ in the working directory
    db.connect(url).dispose()
    engine = create_engine(url)
    assert stored(engine) == ["runs/old/k1/a.pt", str(tmp_path / "runs/old/k1/a.pt")]
    engine.dispose()

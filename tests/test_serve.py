"""``callosum serve``: Datasette on the results database, its canned outcome queries
beside the references, and links to each run's files."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from datetime import datetime, timezone
from pathlib import Path

import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.components import Component
from callosum.framework.plugins import Registry
from callosum.framework.store import db
from callosum.framework.study import parse_study
from test_db import EtaConfig

T0, T1 = datetime(2024, 1, 1, tzinfo=timezone.utc), datetime(2024, 1, 1, 0, 1, tzinfo=timezone.utc)
STUDY = """
name = "served"
[defaults]
body = { name = "arm" }
task = { name = "reach" }
planner = { name = "nf1" }
[[runs]]
label = "p2p nf1 (served)"
[[runs]]
label = "straight, served"
planner = { name = "nf1", eta = 2.0 }
[sweep]
seed = [1, 2]
[reference."p2p nf1 (served)"]
reached = 0.975
"""


def fake_study():
    registry = Registry()
    for kind, name in [("body", "arm"), ("task", "reach"), ("planner", "nf1"), ("executor", "local")]:
        registry.add(kind, Component(name, lambda cfg: cfg, EtaConfig, "a fake"), "tests")
    return parse_study(STUDY, "served.toml", registry)


def write_database(folder: Path) -> str:
    """A results database in ``folder`` with four finished runs and their files under runs/."""
    url = f"sqlite:///{folder / 'results.db'}"
    engine = db.connect(url)
    study = fake_study()
    for spec in study.runs:
        reached = (0.96 if spec.seed == 1 else 0.98) if spec.label.startswith("p2p") else 0.5
        place = folder / "runs" / "served" / spec.key
        place.mkdir(parents=True)
        (place / "rollouts.rrd").write_bytes(f"recording {spec.key}".encode())
        result = db.RunResult(
            [("reached", 0, reached), ("colliding", 0, 1 - reached), ("train_loss", 0, 9.0), ("train_loss", 1, 7.0)],
            [("rollouts", place / "rollouts.rrd")],
        )
        db.record_run(engine, study, spec, result=result, error=None, started_at=T0, finished_at=T1)
    engine.dispose()
    return url


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def get(url: str) -> str:
    with urllib.request.urlopen(url, timeout=5) as response:
        return response.read().decode()


def test_the_canned_queries_read_outcomes_beside_references(tmp_path) -> None:
    """The SQL alone, on sqlite3: what the served pages show."""
    import sqlite3

    from callosum.framework.store.serve import metadata

    url = write_database(tmp_path)
    meta = metadata(tmp_path / "results.db", "127.0.0.1", 8001, tmp_path)
    queries = meta["databases"]["results"]["queries"]
    con = sqlite3.connect(tmp_path / "results.db")
    con.row_factory = sqlite3.Row
    rows = [dict(r) for r in con.execute(queries["outcomes"]["sql"], {"study": ""})]
    assert [(r["study"], r["label"], r["n"]) for r in rows] == [
        ("served", "p2p nf1 (served)", 2),
        ("served", "straight, served", 2),
    ]
    assert rows[0]["reached %"] == "97.00 ± 1.41" and rows[0]["reached % (reference)"] == pytest.approx(97.5)
    assert rows[1]["reached %"] == "50.00 ± 0.00" and rows[1]["reached % (reference)"] is None
    long = [dict(r) for r in con.execute(queries["outcome_metrics"]["sql"], {"study": "served"})]
    assert {r["metric"] for r in long} == {"reached", "colliding"}  # learning curves left out
    runs = [dict(r) for r in con.execute(queries["runs"]["sql"], {"study": "served"})]
    assert len(runs) == 4 and all(r["rollouts"].startswith("http://127.0.0.1:8001/files/runs/served/") for r in runs)
    assert [dict(r) for r in con.execute(queries["outcomes"]["sql"], {"study": "other"})] == []
    con.close()
    assert url


def test_serve_refuses_a_server_database_and_a_missing_file(tmp_path) -> None:
    out = CliRunner().invoke(app, ["serve", "--db", f"sqlite:///{tmp_path / 'none.db'}"])
    assert out.exit_code == 2 and "no results database at" in out.output
    from callosum.framework.store import serve

    with pytest.raises(serve.ServeError, match="needs a SQLite database file"):
        serve.sqlite_file("sqlite://")


def test_serve_without_datasette_says_how_to_install_it(tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "datasette.cli", None)
    url = write_database(tmp_path)
    out = CliRunner().invoke(app, ["serve", "--db", url])
    assert out.exit_code == 2 and "pip install 'callosum[serve]'" in out.output


def test_serve_shows_the_outcome_query_and_links_the_files(tmp_path) -> None:
    pytest.importorskip("datasette", reason="Datasette is not installed: pip install 'callosum[serve]'")
    url = write_database(tmp_path)
    port = free_port()
    callosum = Path(sys.executable).parent / "callosum"
    proc = subprocess.Popen(
        [str(callosum), "serve", "--db", url, "--port", str(port), "--host", "127.0.0.1"],
        cwd=tmp_path / "runs",
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                page = get(f"{base}/results/outcomes?study=served")
                break
            except (urllib.error.URLError, ConnectionError):
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise AssertionError(f"callosum serve did not start: {proc.stdout.read() if proc.stdout else ''}")
                time.sleep(0.2)
        assert "p2p nf1 (served)" in page and "97.00 ± 1.41" in page and "97.5" in page
        runs = json.loads(get(f"{base}/results/runs.json?study=served&_shape=array"))
        assert {r["label"] for r in runs} == {"p2p nf1 (served)", "straight, served"}
        link = runs[0]["rollouts"]
        assert link.startswith(f"{base}/files/runs/served/") and get(link) == f"recording {runs[0]['run']}"
    finally:
        proc.terminate()
        proc.wait(timeout=20)

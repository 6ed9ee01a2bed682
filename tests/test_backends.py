"""Every command on each database backend: run, resume, results (table, CSV, listing)
against SQLite and PostgreSQL (evaluate and view: tests/test_integrity.py)."""

from __future__ import annotations

from typer.testing import CliRunner

from callosum.framework.store import results
from callosum.framework.cli import app
from test_cli import STUDY


def test_run_resume_and_results_on_each_backend(db_url, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(STUDY)
    invoke = lambda *args: CliRunner().invoke(app, [*args, "--db", db_url])
    first = invoke("run", "tiny.toml")
    assert first.exit_code == 0 and "2 finished, 0 failed, 0 already done" in first.output, first.output
    assert "0 finished, 0 failed, 2 already done" in invoke("run", "tiny.toml").output
    tidy = results.metrics("tiny", db=db_url)
    assert tidy.groupby("run").size().nunique() == 1 and tidy["run"].nunique() == 2  # no duplicates
    listing = invoke("results")
    assert listing.exit_code == 0 and "tiny" in listing.output
    table = invoke("results", "tiny")
    assert table.exit_code == 0 and "straight" in table.output
    csv = invoke("results", "tiny", "--csv")
    assert csv.output.count("\n") == len(tidy) + 1

"""Inspecting and comparing runs: show, diff, results --failed, --version, validate's seeds."""

from __future__ import annotations

import re

from typer.testing import CliRunner

from callosum.framework.store import results
from callosum.framework.cli import app
from callosum.framework.store.db import RunResult, connect, record_run
from callosum.framework.store.inspection import config_diff, metric_diff, run_record
from test_results import T0, T1, make_db, make_study


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


def test_show_a_finished_run_in_full(tmp_path) -> None:
    db = make_db(tmp_path)
    key = results.runs("planners", db)["run"][0]
    out = invoke("show", key[:6], "--db", db)
    assert out.exit_code == 0, out.output
    text = out.output
    assert f"run       {key}" in text and "label     nf1" in text and "status    finished" in text
    assert 'planner.name = "nf1"' in text and "planner.eta = 1.0" in text and "seed      0" in text
    assert re.search(r"success +0.9\n", text) and re.search(r"loss +1  \(2 steps\)", text)  # the last step


def test_show_a_failed_run_prints_its_full_error(tmp_path) -> None:
    db = make_db(tmp_path)
    frame = results.runs("planners", db)
    key = frame[frame["status"] == "failed"]["run"].item()
    out = invoke("show", key, "--db", db)
    assert out.exit_code == 0 and "status    failed" in out.output and "error:\n  boom" in out.output


def test_results_failed_lists_failed_runs(tmp_path) -> None:
    db = make_db(tmp_path)
    out = invoke("results", "planners", "--failed", "--db", db)
    assert out.exit_code == 0, out.output
    assert "line" in out.output and "boom" in out.output and "nf1" not in out.output


def test_a_key_in_two_studies_needs_study(tmp_path) -> None:
    db = make_db(tmp_path)
    other = make_study().model_copy(update={"name": "copy"})
    engine = connect(db)
    record_run(
        engine, other, other.runs[0], result=RunResult([("success", 0, 0.5)]), error=None, started_at=T0, finished_at=T1
    )
    engine.dispose()
    key = other.runs[0].key
    out = invoke("show", key, "--db", db)
    assert out.exit_code == 2 and "several studies (copy, planners): choose one with --study" in out.output
    out = invoke("show", key, "--db", db, "--study", "copy")
    assert out.exit_code == 0 and "study     copy" in out.output and re.search(r"success +0.5", out.output)
    assert run_record(key, db, study="planners").last_metrics()["success"] == 0.9


def test_unknown_or_ambiguous_run_is_one_line(tmp_path) -> None:
    db = make_db(tmp_path)
    out = invoke("show", "zzzz", "--db", db)
    assert out.exit_code == 2 and "run 'zzzz': 0 runs match" in out.output and "Traceback" not in out.output
    out = invoke("show", "", "--db", db)
    assert out.exit_code == 2 and "4 runs match" in out.output
    missing = invoke("show", "ab", "--db", f"sqlite:///{tmp_path / 'none.db'}")
    assert missing.exit_code == 2 and "Traceback" not in missing.output


def test_diff_shows_config_and_metric_differences(tmp_path) -> None:
    db = make_db(tmp_path)
    nf1_0, nf1_1, line_0, _ = make_study().runs
    a, b = run_record(nf1_0.key, db), run_record(line_0.key, db)
    changed = {k: (va, vb) for k, va, vb in config_diff(a, b)}
    assert changed["planner.name"] == ("nf1", "straight-line")
    assert changed["planner.eta"] == (1.0, "—") and changed["planner.steps"] == ("—", 50)
    assert "evaluation.n" not in changed  # equal values are left out
    names = [m for m, *_ in metric_diff(a, b)]
    assert names == ["success"]  # NaN vs 0.9; collisions and loss are equal
    out = invoke("diff", nf1_0.key, nf1_1.key, "--db", db)
    assert out.exit_code == 0, out.output
    assert "seed" in out.output and "success" in out.output and "-0.1" in out.output
    assert "planner.name" not in out.output


def test_version() -> None:
    """`callosum --version` is the package's version, the one CITATION.cff states."""
    from importlib.metadata import version
    from pathlib import Path

    out = invoke("--version")
    assert out.exit_code == 0 and out.output.strip() == f"callosum {version('callosum')}"
    citation = (Path(__file__).parents[1] / "CITATION.cff").read_text()
    assert f"\nversion: {version('callosum')}\n" in citation


def test_validate_lists_each_runs_seed(tmp_path, monkeypatch) -> None:
    from test_cli import STUDY as TINY

    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(TINY.replace("seed = 3", "seed = 7"))
    out = invoke("validate", "tiny.toml")
    assert out.exit_code == 0 and out.output.count("seed 7") == 2

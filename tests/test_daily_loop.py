"""The daily loop, second pass (issue 34, requirement 7): ``--set`` runs beside the file's
own with their overrides; ``callosum results`` fitting 100 columns, ``--columns`` and
``--wide``; a broken plugin reported once and skipped; ``callosum view`` without a
display; the MLflow export to SQLite with probe results; ``callosum export parquet``."""

from __future__ import annotations

import os
import subprocess
from datetime import datetime, timezone

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.store import mlflow_export, results
from callosum.framework.store.engines import connect
from test_cli import STUDY
from test_export_mlflow import fake_mlflow  # noqa: F401  (a fixture)
from test_plugin_errors import callosum
from test_plugins import EXTERNAL, _install_fake_distribution
from test_serve import write_database

DB = "sqlite:///results.db"


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


@pytest.fixture
def tiny(tmp_path, monkeypatch):
    """The planner study of test_cli run once as the file says, then once with --set."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(STUDY)
    assert invoke("run", "tiny.toml").exit_code == 0
    done = invoke("run", "tiny.toml", "--set", "evaluation.n=20")
    assert done.exit_code == 0 and "2 finished" in done.output, done.output
    return tmp_path


# -- a. --set runs beside the file's own ---------------------------------------------------


def test_set_runs_are_shown_beside_the_files_own_with_their_overrides(tiny) -> None:
    frame = results.runs("tiny", db=DB)
    assert frame["label"].tolist() == ["nf1", "nf1", "straight", "straight"]
    assert frame["overrides"].tolist() == ["", "evaluation.n=20", "", "evaluation.n=20"]
    assert frame["evaluation.n"].tolist() == [40, 20, 40, 20]
    assert results.labelled("tiny", "nf1", DB) == frame["run"].tolist()[:1]  # the file's own
    groups = results.grouped("tiny", db=DB).drop_duplicates("group")
    assert groups[["group", "overrides"]].values.tolist() == [
        ["nf1", ""],
        ["nf1 [--set]", "evaluation.n=20"],
        ["straight", ""],
        ["straight [--set]", "evaluation.n=20"],
    ]
    table = invoke("results", "tiny")
    assert table.exit_code == 0, table.output
    header = table.output.splitlines()[1]
    assert "overrides" in header and table.output.count("evaluation.n=20") == 2
    summary = results.summary("tiny", db=DB)
    assert list(summary.columns[:3]) == ["run", "label", "overrides"]


def test_a_file_edited_after_its_runs_shows_them_as_they_are(tiny) -> None:
    later = datetime.now(timezone.utc).timestamp() + 60
    os.utime(tiny / "tiny.toml", (later, later))  # no longer what they were run from
    frame = results.runs("tiny", db=DB)
    assert frame["evaluation.n"].tolist() == [20, 20] and (frame["overrides"] == "").all()


def test_running_the_file_again_shows_its_own_runs_only(tiny) -> None:
    assert "2 already done" in invoke("run", "tiny.toml").output
    frame = results.runs("tiny", db=DB)
    assert frame["evaluation.n"].tolist() == [40, 40] and (frame["overrides"] == "").all()
    assert len(results.runs("tiny", db=DB)) == 2 and len(results.metrics("tiny", db=DB, retired=True).run.unique()) == 4


def test_a_files_runs_are_found_when_their_code_changed_since() -> None:
    """The file's runs as parsed now have new keys (their planner's code changed), so they
    are found by label and config, a new default of that planner is no override, and the
    --set run beside them is named by what --set changed."""
    import json
    import types

    from callosum.framework.store.file_runs import _beside

    def run(key, label, eta, n):
        config = {"planner": {"name": "nf1", "eta": eta}, "evaluation": {"n": n}, "seed": 0}
        return types.SimpleNamespace(key=key, label=label, config=json.dumps(config))

    rows = [run("old-own", "nf1", 1.0, 40), run("set", "nf1", 1.0, 20)]
    now = {"planner": {"name": "nf1", "eta": 2.0, "new_field": 3}, "evaluation": {"n": 40}, "seed": 0}
    own = [("new-own", now, {"planner": "callosum src:new"}, "nf1")]
    codes = {"old-own": {"planner": "callosum src:old"}, "set": {"planner": "callosum src:old"}}
    shown = _beside(["set"], rows, own, codes)
    assert shown.keys == ["old-own", "set"] and shown.overrides == {"set": "evaluation.n=20"}


# -- b. a table that fits, --columns, --wide ---------------------------------------------


def test_results_fit_100_columns_by_default(tmp_path) -> None:
    url = write_database(tmp_path)
    table = invoke("results", "served", "--db", url)
    assert table.exit_code == 0, table.output
    lines = table.output.splitlines()
    assert max(map(len, lines)) <= 100 and "reached %" in lines[1] and "dissertation" in table.output
    per_run = invoke("results", "served", "--runs", "--db", url)
    assert per_run.exit_code == 0 and max(map(len, per_run.output.splitlines())) <= 100
    assert "reached" in per_run.output.splitlines()[1]


def test_columns_choose_and_wide_shows_every_column(tiny) -> None:
    default = invoke("results", "tiny")
    header = default.output.splitlines()[1]
    assert max(map(len, default.output.splitlines())) <= 100
    assert "reached" in header and "thick_contact" not in header
    assert "--wide shows all" in default.output
    chosen = invoke("results", "tiny", "--columns", "thick_contact,reached")
    header = chosen.output.splitlines()[1]
    assert chosen.exit_code == 0 and header.index("thick_contact") < header.index("reached")
    assert "colliding" not in header and "--wide" not in chosen.output
    wide = invoke("results", "tiny", "--wide")
    header = wide.output.splitlines()[1]
    assert {"reached", "colliding", "thick_contact", "mean_steps"} <= set(header.replace("┃", " ").split())
    bad = invoke("results", "tiny", "--columns", "reched")
    assert bad.exit_code == 2 and "--columns: no column 'reched' (columns: reached," in bad.output


# -- c. a plugin that fails to import ----------------------------------------------------

BROKEN_STUDY = """\
name = "uses-broken"
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
[[runs]]
label = "net"
architecture = { name = "broken-net" }
"""


def test_a_broken_plugin_is_reported_once_and_only_a_study_using_it_fails(tmp_path) -> None:
    _install_fake_distribution(
        tmp_path,
        "ext_mixed",
        {"ext_broken": "ext_broken", "ext_wide": "ext_wide"},
        {"ext_broken": "import no_such_module_anywhere\n", "ext_wide": EXTERNAL},
    )
    line = (
        "plugin 'ext_broken' (distribution 'ext_mixed') failed to import: "
        "ModuleNotFoundError: No module named 'no_such_module_anywhere'"
    )
    (tmp_path / "ok.toml").write_text(STUDY)
    (tmp_path / "uses.toml").write_text(BROKEN_STUDY)
    ok = callosum(tmp_path, "validate", "ok.toml")
    assert ok.returncode == 0 and ok.stderr.strip() == line, ok.stderr  # once, one line, and on
    assert "2 run(s)" in ok.stdout
    uses = callosum(tmp_path, "validate", "uses.toml")
    assert uses.returncode == 2 and "Traceback" not in uses.stderr
    assert uses.stderr.count("failed to import") == 2  # the report, then the study's error naming it
    error = uses.stderr.strip().splitlines()[-1]
    assert "unknown architecture 'broken-net'" in error and f"{line}: it may provide 'broken-net'" in error


# -- d. callosum view without a display ----------------------------------------------------


def test_view_without_a_display_serves_the_web_viewer_on_loopback(tmp_path, monkeypatch) -> None:
    url = write_database(tmp_path)
    key = results.runs("served", db=url)["run"][0]
    calls = []
    monkeypatch.setattr(subprocess, "call", lambda args, **kw: calls.append((args, kw)) or 0)
    monkeypatch.setattr("sys.platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = invoke("view", key[:8], "--db", url, "--port", "9123")
    assert out.exit_code == 0, out.output
    ((args, kw),) = calls
    grpc = args[args.index("--port") + 1]
    assert args[1:6] == ["--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", "9123"]
    assert args[-1] == str(tmp_path / "runs" / "served" / key / "rollouts.rrd")
    address = f"http://127.0.0.1:9123/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
    assert address in out.output and "ssh -L 9123:127.0.0.1:9123" in out.output
    assert kw["env"]["RUST_LOG"] == "warn"
    calls.clear()
    monkeypatch.setenv("DISPLAY", ":0")
    assert invoke("view", key[:8], "--db", url).exit_code == 0
    assert calls[0][0][1:] == [args[-1]]  # a display: the native viewer on the file
    calls.clear()
    assert invoke("view", key[:8], "--db", url, "--web").exit_code == 0 and "--serve-web" in calls[0][0]


# -- f, g. exports: MLflow in SQLite with probe results, and Parquet ----------------------


def _probed(folder) -> tuple[str, str]:
    """``write_database``'s database with one probe run on its first run."""
    from callosum.framework.probes.store import record_probe

    url = write_database(folder)
    key = results.runs("served", db=url)["run"][0]
    columns = {
        "unit": np.array([0, 1, -1]),
        "layer": np.array(["h1", "h1", "all"]),
        "side": np.array(["left", "right", "all"]),
        "condition": np.array(["", "", ""]),
        "step": np.zeros(3, dtype=int),
        "name": np.array(["r2", "r2", "mean_r2"]),
        "value": np.array([0.5, 0.25, 0.375]),
    }
    engine = connect(url)
    now = datetime.now(timezone.utc)
    record_probe(
        engine, key, "lesion", "p1", {}, columns=columns, artifacts=[], error=None, started_at=now, finished_at=now
    )
    engine.dispose()
    return url, key


def test_mlflow_export_writes_probe_results_as_parquet(tmp_path, fake_mlflow) -> None:  # noqa: F811
    url, key = _probed(tmp_path)
    _, runs = mlflow_export.study_runs("served", url)
    probed = [r for r in runs if r.probes is not None]
    assert [r.key for r in probed] == [key] and probed[0].tags["callosum.probes"] == "lesion"
    out = invoke("export", "mlflow", "served", "--to", str(tmp_path / "mlflow.db"), "--db", url)
    assert out.exit_code == 0, out.output
    assert [c[2:] for c in fake_mlflow.calls if c[0] == "artifact"] == [("probe_results.parquet", 3)]


def test_mlflow_export_takes_a_tracking_uri_and_refuses_a_file_store(tmp_path) -> None:
    assert mlflow_export.tracking_uri("postgresql://u@h/mlflow") == "postgresql://u@h/mlflow"
    assert mlflow_export.tracking_uri(tmp_path / "a" / "m.db") == f"sqlite:///{tmp_path / 'a' / 'm.db'}"
    assert (tmp_path / "a").is_dir()
    with pytest.raises(mlflow_export.ExportError, match="a directory .MLflow's file store.; give a SQLite file"):
        mlflow_export.tracking_uri(tmp_path)


def test_export_parquet_writes_runs_metrics_and_probe_results(tmp_path) -> None:
    pytest.importorskip("pyarrow")
    url, key = _probed(tmp_path)
    out = invoke("export", "parquet", "served", "--to", str(tmp_path / "pq"), "--db", url)
    assert out.exit_code == 0, out.output
    assert "probe_results.parquet (3 rows)" in out.output
    probes = pd.read_parquet(tmp_path / "pq" / "probe_results.parquet")
    assert probes["run"].tolist() == [key] * 3 and probes["value"].sum() == pytest.approx(1.125)
    assert len(pd.read_parquet(tmp_path / "pq" / "metrics.parquet")) == len(results.metrics("served", db=url))
    assert (
        pd.read_parquet(tmp_path / "pq" / "runs.parquet")["run"].tolist()
        == results.runs("served", db=url)["run"].tolist()
    )
    gone = invoke("export", "parquet", "nope", "--to", str(tmp_path / "pq"), "--db", url)
    assert gone.exit_code == 2 and "no study 'nope'" in gone.output

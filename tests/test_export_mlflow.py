"""``callosum export mlflow``: a study's runs as MLflow runs in an SQLite tracking
database. The mapping is tested without MLflow, the writing with MLflow mocked, and once
for real when MLflow is installed (``pip install 'callosum[mlflow]'``; skipped otherwise)."""

from __future__ import annotations

import sys
import types

import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.store import mlflow_export
from test_serve import write_database


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


def test_the_mapping_params_metrics_with_steps_and_tags(tmp_path) -> None:
    url = write_database(tmp_path)
    description, runs = mlflow_export.study_runs("served", url)
    assert [r.name for r in runs] == ["p2p nf1 (served)", "p2p nf1 (served)", "straight, served", "straight, served"]
    first = runs[0]
    assert first.status == "FINISHED" and first.end_ms - first.start_ms == 60_000
    assert first.params["planner.eta"] == "1.0" and first.params["planner.name"] == "nf1"
    assert first.params["seed"] == "1" and "evaluation.n" in first.params  # the whole resolved config
    assert ("reached", 0.96, 0) in first.metrics
    assert [(v, s) for n, v, s in first.metrics if n == "train_loss"] == [(9.0, 0), (7.0, 1)]  # a curve by epoch
    assert first.tags["callosum.run"] == first.key and first.tags["callosum.seed"] == "1"
    assert first.tags["callosum.status"] == "finished" and first.tags["callosum.study"] == "served"
    assert first.tags["callosum.artifact.rollouts"] == str(tmp_path / "runs" / "served" / first.key / "rollouts.rrd")
    with pytest.raises(KeyError, match="no study 'nope'"):
        mlflow_export.study_runs("nope", url)


class FakeClient:
    """What MlflowClient is asked to do, without MLflow."""

    calls: list = []
    runs: dict = {}
    experiments: list = []

    def __init__(self, tracking_uri: str) -> None:
        self.calls.append(("client", tracking_uri))

    def get_experiment_by_name(self, name):
        return None

    def create_experiment(self, name, artifact_location=None):
        self.experiments.append((name, artifact_location))
        return "7"

    def set_experiment_tag(self, experiment_id, key, value):
        self.calls.append(("experiment_tag", key, value))

    def search_runs(self, experiment_ids, filter_string):
        key = filter_string.split("'")[1]
        return [types.SimpleNamespace(info=types.SimpleNamespace(run_id=r)) for r, k in self.runs.items() if k == key]

    def delete_run(self, run_id):
        self.calls.append(("delete", run_id))
        del self.runs[run_id]

    def create_run(self, experiment_id, start_time, tags, run_name):
        run_id = f"r{len(self.calls)}"
        self.runs[run_id] = tags["callosum.run"]
        self.calls.append(("create", experiment_id, run_name, start_time))
        return types.SimpleNamespace(info=types.SimpleNamespace(run_id=run_id))

    def log_batch(self, run_id, metrics=(), params=(), tags=()):
        self.calls.append(("batch", run_id, len(metrics), len(params), len(tags)))

    def set_terminated(self, run_id, status, end_time):
        self.calls.append(("terminated", run_id, status))

    def log_artifact(self, run_id, local_path):
        import pandas as pd

        self.calls.append(
            ("artifact", run_id, __import__("os").path.basename(local_path), len(pd.read_parquet(local_path)))
        )


@pytest.fixture
def fake_mlflow(monkeypatch):
    FakeClient.calls, FakeClient.runs, FakeClient.experiments = [], {}, []
    entities = types.ModuleType("mlflow.entities")
    entities.Metric = lambda key, value, timestamp, step: (key, value, timestamp, step)
    entities.Param = lambda key, value: (key, value)
    entities.RunTag = lambda key, value: (key, value)
    tracking = types.ModuleType("mlflow.tracking")
    tracking.MlflowClient = FakeClient
    root = types.ModuleType("mlflow")
    for name, module in (("mlflow", root), ("mlflow.entities", entities), ("mlflow.tracking", tracking)):
        monkeypatch.setitem(sys.modules, name, module)
    return FakeClient


def test_export_with_mlflow_mocked_batches_and_replaces(tmp_path, fake_mlflow, monkeypatch) -> None:
    url = write_database(tmp_path)
    monkeypatch.setattr(mlflow_export, "BATCH", {"metrics": 3, "params": 5, "tags": 4})
    out = invoke("export", "mlflow", "served", "--to", str(tmp_path / "mlflow.db"), "--db", url)
    assert out.exit_code == 0, out.output
    assert "4 runs written to" in out.output and "(id 7)" in out.output
    calls = fake_mlflow.calls
    assert calls[0] == ("client", f"sqlite:///{(tmp_path / 'mlflow.db').resolve()}")  # no file store
    assert fake_mlflow.experiments == [("served", (tmp_path / "mlartifacts" / "served").resolve().as_uri())]
    creates = [c for c in calls if c[0] == "create"]
    assert [c[2] for c in creates] == ["p2p nf1 (served)"] * 2 + ["straight, served"] * 2
    batches = [c for c in calls if c[0] == "batch" and c[1] == "r1"]
    assert max(b[2] for b in batches) <= 3 and max(b[3] for b in batches) <= 5 and max(b[4] for b in batches) <= 4
    assert sum(b[2] for b in batches) == 4  # reached, colliding, train_loss at epochs 0 and 1
    assert [c[2] for c in calls if c[0] == "terminated"] == ["FINISHED"] * 4
    again = invoke("export", "mlflow", "served", "--to", str(tmp_path / "mlflow.db"), "--db", url)
    assert again.exit_code == 0 and "(4 exported before, replaced)" in again.output
    assert len([c for c in fake_mlflow.calls if c[0] == "delete"]) == 4 and len(fake_mlflow.runs) == 4


def test_export_without_mlflow_says_how_to_install_it(tmp_path, monkeypatch) -> None:
    url = write_database(tmp_path)
    monkeypatch.setitem(sys.modules, "mlflow", None)
    monkeypatch.setitem(sys.modules, "mlflow.entities", None)
    out = invoke("export", "mlflow", "served", "--to", str(tmp_path / "mlflow.db"), "--db", url)
    assert out.exit_code == 2
    assert out.output.strip() == mlflow_export.INSTALL


def test_export_of_an_unknown_study_is_one_line(tmp_path, fake_mlflow) -> None:
    url = write_database(tmp_path)
    out = invoke("export", "mlflow", "nope", "--to", str(tmp_path / "mlflow.db"), "--db", url)
    assert out.exit_code == 2 and "no study 'nope'" in out.output and len(out.output.strip().splitlines()) == 1


def test_export_writes_a_real_mlflow_sqlite_database(tmp_path, monkeypatch) -> None:
    pytest.importorskip("mlflow", reason="MLflow is not installed: pip install 'callosum[mlflow]'")
    from mlflow.tracking import MlflowClient

    url = write_database(tmp_path)
    store = tmp_path / "mlflow.db"
    monkeypatch.delenv("MLFLOW_ALLOW_FILE_STORE", raising=False)  # none needed
    monkeypatch.chdir(tmp_path)
    for _ in range(2):  # a second export replaces the first
        out = invoke("export", "mlflow", "served", "--to", str(store), "--db", url)
        assert out.exit_code == 0, out.output
    assert store.is_file() and not (tmp_path / "mlruns").exists()
    client = MlflowClient(tracking_uri=f"sqlite:///{store}")
    experiment = client.get_experiment_by_name("served")
    runs = client.search_runs([experiment.experiment_id])
    assert sorted(r.info.run_name for r in runs) == ["p2p nf1 (served)"] * 2 + ["straight, served"] * 2
    run = next(r for r in runs if r.data.tags["callosum.seed"] == "1" and r.info.run_name.startswith("p2p"))
    assert run.info.status == "FINISHED" and run.data.params["planner.eta"] == "1.0"
    assert run.data.metrics["reached"] == pytest.approx(0.96)
    history = client.get_metric_history(run.info.run_id, "train_loss")
    assert [(m.step, m.value) for m in sorted(history, key=lambda m: m.step)] == [(0, 9.0), (1, 7.0)]
    assert run.data.tags["callosum.status"] == "finished" and len(run.data.tags["callosum.run"]) > 8

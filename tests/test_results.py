"""Reading results: the tidy metrics frame, the runs table and the summary pivot."""

from __future__ import annotations

import math
from datetime import datetime, timedelta, timezone

import pytest
from pydantic import Field

from callosum.framework.store import results
from callosum.framework.components import Component, ComponentConfig
from callosum.framework.store.db import RunResult, connect, record_run, register_study
from callosum.framework.plugins import Registry
from callosum.framework.study import Study, parse_study

T0 = datetime(2024, 1, 1, tzinfo=timezone.utc)
T1 = T0 + timedelta(seconds=2)


class NF1Config(ComponentConfig):
    eta: float = Field(1.0, gt=0)


class LineConfig(ComponentConfig):
    steps: int = 50


class EmptyConfig(ComponentConfig):
    pass


STUDY = """
name = "planners"
[defaults]
body = { name = "arm" }
task = { name = "reach" }
[[runs]]
label = "nf1"
planner = { name = "nf1" }
[[runs]]
label = "line"
planner = { name = "straight-line" }
[sweep]
seed = [0, 1]
"""


def make_study() -> Study:
    registry = Registry()
    for kind, name, config in [
        ("body", "arm", EmptyConfig),
        ("task", "reach", EmptyConfig),
        ("planner", "nf1", NF1Config),
        ("planner", "straight-line", LineConfig),
        ("executor", "local", EmptyConfig),
    ]:
        registry.add(kind, Component(name, lambda cfg: cfg, config, "a fake"), "tests")
    make_study.registry = registry
    return parse_study(STUDY, "planners.toml", registry)


@pytest.fixture
def db(tmp_path) -> str:
    return make_db(tmp_path)


def make_db(folder) -> str:
    """A database with runs nf1/seed 0, nf1/seed 1, line/seed 0 finished; line/seed 1 failed."""
    folder.mkdir(parents=True, exist_ok=True)
    url = f"sqlite:///{folder / 'results.db'}"
    engine = connect(url)
    study = make_study()
    nf1_0, nf1_1, line_0, line_1 = study.runs
    for spec, success in [(nf1_0, 0.9), (nf1_1, 0.8), (line_0, math.nan)]:
        metrics = [("success", 0, success), ("collisions", 0, 0.0), ("loss", 0, 2.0), ("loss", 5, 1.0)]
        record_run(engine, study, spec, result=RunResult(metrics), error=None, started_at=T0, finished_at=T1)
    record_run(engine, study, line_1, result=RunResult([("loss", 0, 9.0)]), error="boom", started_at=T0, finished_at=T1)
    engine.dispose()
    return url


def test_metrics_is_tidy_with_params_as_columns(db: str) -> None:
    frame = results.metrics("planners", db)
    assert list(frame.columns) == [
        "study",
        "run",
        "label",
        "status",
        "seed",
        "body.name",
        "task.name",
        "planner.name",
        "planner.eta",
        "evaluation.n",
        "evaluation.record",
        "evaluation.stream",
        "evaluation.budget_factor",
        "evaluation.budget_margin",
        "evaluation.strict",
        "planner.steps",
        "name",
        "step",
        "value",
    ]
    assert len(frame) == 3 * 4 and set(frame["status"]) == {"finished"}
    nf1 = frame[(frame["label"] == "nf1") & (frame["seed"] == 1) & (frame["name"] == "success")]
    assert nf1["value"].tolist() == [0.8] and nf1["planner.eta"].tolist() == [1.0]
    assert frame["step"].dtype == "int64" and frame["evaluation.n"].tolist()[0] == 1000
    line = frame[frame["label"] == "line"]
    assert line["planner.eta"].isna().all() and (line["planner.steps"] == 50).all()
    assert math.isnan(line[line["name"] == "success"]["value"].item())  # NaN preserved


def test_metrics_can_include_failed_runs(db: str) -> None:
    frame = results.metrics("planners", db, include_failed=True)
    failed = frame[frame["status"] == "failed"]
    assert failed[["label", "seed", "name", "value"]].values.tolist() == [["line", 1, "loss", 9.0]]


def test_runs_lists_every_run(db: str) -> None:
    frame = results.runs("planners", db)
    assert list(frame.columns[:6]) == ["run", "label", "status", "seed", "duration_s", "error"]
    assert frame["status"].tolist() == ["finished", "finished", "finished", "failed"]
    assert frame["error"].tolist()[-1] == "boom" and frame["duration_s"].tolist() == [2.0] * 4
    assert frame["run"].tolist() == [r.key for r in make_study().runs]


def test_labelled_lists_a_label_s_finished_runs_and_names_the_labels_when_none(db: str) -> None:
    keys = [r.key for r in make_study().runs]
    assert results.labelled("planners", "nf1", db) == keys[:2]
    assert results.labelled("planners", "line", db) == keys[2:3]  # seed 1 failed
    with pytest.raises(
        LookupError, match=r"no finished runs labelled 'nf2' in study 'planners' \(labels: 'nf1', 'line'\)"
    ):
        results.labelled("planners", "nf2", db)


def test_summary_pivots_varying_params_and_last_step(db: str) -> None:
    table = results.summary("planners", db)
    assert list(table.columns) == [
        "run",
        "label",
        "planner.name",
        "planner.eta",
        "planner.steps",
        "seed",
        "success",
        "collisions",
        "loss",
    ]
    assert table["label"].tolist() == ["nf1", "nf1", "line"]
    assert table["seed"].tolist() == [0, 1, 0]
    assert table["loss"].tolist() == [1.0, 1.0, 1.0]  # value at the last step
    assert table["success"].tolist()[:2] == [0.9, 0.8] and math.isnan(table["success"].tolist()[2])


def test_unknown_study_names_the_known_ones(db: str) -> None:
    with pytest.raises(KeyError, match="no study 'nope' in .*known: planners"):
        results.metrics("nope", db)


def test_missing_database_is_not_created(tmp_path) -> None:
    path = tmp_path / "none.db"
    with pytest.raises(FileNotFoundError):
        results.metrics("planners", f"sqlite:///{path}")
    assert not path.exists()


def test_accepts_an_engine(db: str) -> None:
    engine = connect(db)
    assert len(results.runs("planners", engine)) == 4
    engine.dispose()


def test_runs_edited_out_of_the_study_are_retired_not_lost(db: str) -> None:
    before = set(results.metrics("planners", db)["run"])
    edited = parse_study(STUDY.replace("seed = [0, 1]", "seed = [0]"), "planners.toml", make_study.registry)
    (nf1_0, line_0) = edited.runs
    engine = connect(db)
    register_study(engine, edited)  # what `callosum run` does first
    engine.dispose()
    shown = set(results.metrics("planners", db)["run"])
    assert shown == {nf1_0.key, line_0.key} & before and len(shown) == 2
    assert list(results.summary("planners", db)["run"]) == [nf1_0.key, line_0.key]  # the file's order
    assert set(results.metrics("planners", db, retired=True)["run"]) == before
    assert set(results.summary("planners", db, retired=True)["run"]) == before


def test_unfinished_counts_the_file_runs_not_finished_yet(db: str) -> None:
    assert results.unfinished("planners", db) == (1, 4)  # line / seed 1 failed
    # an edited file registered by an interrupted `callosum run`: its line runs are new
    text = STUDY.replace('"straight-line" }', '"straight-line", steps = 7 }')
    engine = connect(db)
    register_study(engine, parse_study(text, "planners.toml", make_study.registry))
    engine.dispose()
    assert results.unfinished("planners", db) == (2, 4)
    assert results.unfinished("no-such-study", db) == (0, 0)


def test_grouped_pools_seeds_but_splits_configs_sharing_a_label(tmp_path) -> None:
    # Two recipes under one label (a recipe since changed, kept with --retired) must not
    # be pooled: they come back as two groups named by the key that differs.
    url = f"sqlite:///{tmp_path / 'results.db'}"
    engine = connect(url)
    text = STUDY.replace('planner = { name = "straight-line" }', 'planner = { name = "nf1", eta = 2.0 }')
    text = text.replace('label = "line"', 'label = "nf1"')
    make_study()
    study = parse_study(text, "planners.toml", make_study.registry)
    for spec, success in zip(study.runs, [0.9, 0.8, 0.5, 0.7]):
        record_run(
            engine, study, spec, result=RunResult([("success", 0, success)]), error=None, started_at=T0, finished_at=T1
        )
    engine.dispose()
    stats = results.grouped("planners", url)
    rows = stats[stats["metric"] == "success"].set_index("group")
    assert sorted(rows.index) == ["nf1 [planner.eta=1.0]", "nf1 [planner.eta=2.0]"]
    assert rows.at["nf1 [planner.eta=1.0]", "n"] == 2 and rows.at["nf1 [planner.eta=1.0]", "mean"] == pytest.approx(
        0.85
    )
    assert rows.at["nf1 [planner.eta=2.0]", "mean"] == pytest.approx(0.6)
    # one config per label: the group is the label itself
    stats = results.grouped("planners", make_db(tmp_path / "one"))
    assert set(stats["group"]) == {"nf1", "line"}
    table = results.outcome_table(stats.assign(metric=stats["metric"].replace({"success": "reached"})))
    assert table.iloc[0, 0] == "nf1 (n = 2)" and table.iloc[1, 0].startswith("line")
    assert table.loc[0, "reached %"] == "85.00 ± 7.07"


def test_results_of_a_study_whose_every_run_failed_is_a_table_and_a_line(tmp_path, monkeypatch):
    """No finished run: an empty table and the line saying so, not a pandas traceback."""
    from typer.testing import CliRunner

    from callosum.framework.cli import app
    from callosum.framework.runner import run_study
    from callosum.framework.study import load_study

    (tmp_path / "fail.toml").write_text(
        'name = "allfail"\n[defaults]\nbody = { name = "one-arm-planar" }\ntask = { name = "self-touching" }\n'
        'evaluation = { n = 20, record = 0 }\n[[runs]]\nlabel = "broken"\nplanner = { name = "nf1" }\n'
    )
    url = f"sqlite:///{tmp_path / 'f.db'}"
    assert run_study(load_study(tmp_path / "fail.toml"), url, tmp_path / "runs")["failed"] == 1
    done = CliRunner().invoke(app, ["results", "allfail", "--db", url])
    assert done.exit_code == 0, done.output
    assert "have not finished" in done.output and "Traceback" not in done.output

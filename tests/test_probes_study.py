"""Probes through a study file and the CLI: validation, keyed results, adding a probe to
a finished study, ``callosum probe``, and a failing probe leaving the run's rows alone."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from callosum.framework.store import results
from callosum.framework.cli import app
from callosum.framework.study import StudyError, parse_study

DB = "sqlite:///results.db"
STUDY = """\
name = "probe-smoke"
seed = 2

[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
architecture = { name = "feedforward" }
training = { trajectories = 150, epochs = 2, patience = 2 }
evaluation = { n = 30, record = 1 }
probes = [
  { name = "lesion", blocks = ["h1->out"], fractions = [0.0, 1.0], n = 20 },
  { name = "time-course", n = 10 },
]

[[runs]]
label = "ff"
"""


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


@pytest.fixture
def study(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(STUDY)
    return tmp_path / "s.toml"


def test_probe_study_end_to_end(study, monkeypatch):
    first = invoke("run", str(study))
    assert first.exit_code == 0, first.output
    tidy = results.probes("probe-smoke", db=DB)
    assert set(tidy["probe"]) == {"lesion", "time-course"} and (tidy["label"] == "ff").all()
    assert set(tidy.columns) >= {"run", "probe", "probe_key", "unit", "layer", "side", "condition", "name", "value"}
    lesion = results.probes("probe-smoke", probe="lesion", db=DB)
    reached = lesion[(lesion.name == "reached") & (lesion.condition == "h1->out")]["value"]
    assert len(reached) == 2

    # adding a probe to the finished study runs only the new probe
    study.write_text(
        STUDY.replace(
            '  { name = "time-course", n = 10 },',
            '  { name = "time-course", n = 10 },\n  { name = "posture-field", grid = 4 },',
        )
    )
    again = invoke("run", str(study))
    assert again.exit_code == 0, again.output
    assert again.output.count("probe ") == 1 and "posture-field" in again.output
    assert "1 already done" in again.output
    assert set(results.probes("probe-smoke", db=DB)["probe"]) == {"lesion", "time-course", "posture-field"}

    # `callosum show` lists the run's probes, each with its key, status and rows
    shown = invoke("show", tidy["run"].iloc[0][:8]).output
    listed = shown[shown.index("probes (") :].splitlines()[1:]
    assert sorted(line.split()[0] for line in listed) == ["lesion", "posture-field", "time-course"]
    assert all(" finished " in line and line.endswith(" rows") for line in listed)

    # one probe on an existing run from the command line, then the same config again
    run = tidy["run"].iloc[0]
    one = invoke(
        "probe", run[:6], "lesion", "--set", "blocks=['h2->out']", "--set", "fractions=[0, 1]", "--set", "n=10"
    )
    assert one.exit_code == 0, one.output
    assert "lesion" in one.output and "rows" in one.output
    assert (
        "already done"
        in invoke(
            "probe", run[:6], "lesion", "--set", "blocks=['h2->out']", "--set", "fractions=[0, 1]", "--set", "n=10"
        ).output
    )
    # a unit set chosen by an earlier probe's rows: every unit posture-field fitted
    chosen = invoke(
        "probe",
        run[:6],
        "lesion",
        "--set",
        'selected={ fitted = { probe = "posture-field", name = "r2" } }',
        "--set",
        "fractions=[0, 1]",
        "--set",
        "n=10",
        "--set",
        "figures=false",
    )
    assert chosen.exit_code == 0, chosen.output
    lesion = results.probes("probe-smoke", probe="lesion", db=DB)
    assert lesion[(lesion.name == "units") & (lesion.condition == "fitted")]["value"].tolist() == [32]
    none_yet = invoke("probe", run[:6], "lesion", "--set", 'selected={ s = { probe = "bimanual", name = "class" } }')
    assert none_yet.exit_code == 1 and "no finished results" in none_yet.output
    bad = invoke("probe", run[:6], "fixed-points")
    assert bad.exit_code == 2 and "recurrent" in bad.output
    unknown = invoke("probe", run[:6], "lesion", "--set", "bogus=1")
    assert unknown.exit_code == 2 and "--set bogus" in unknown.output

    # a probe that raises is recorded as failed; the run's rows stay
    from callosum.plugins.probes.posture_field import PostureField

    def boom(self, ctx):
        raise RuntimeError("probe exploded")

    monkeypatch.setattr(PostureField, "run", boom)
    failed = invoke("probe", run[:6], "posture-field", "--set", "grid=5")
    assert failed.exit_code == 1 and "probe exploded" in failed.output
    assert len(results.metrics("probe-smoke", db=DB)) > 0
    from callosum.framework.store.db import connect
    from callosum.framework.probes import store

    runs = store.probe_runs(connect(DB), [run])
    failures = runs[runs.status == "failed"]
    assert set(failures["probe"]) == {"lesion", "posture-field"}  # the selection that found nothing, and boom
    assert "probe exploded" in failures[failures.probe == "posture-field"]["error"].iloc[0]
    figures = [
        p for key in runs[runs.status == "finished"]["probe_key"] for _, p, _ in store.artifacts(connect(DB), run, key)
    ]
    assert any(p.suffix == ".png" and p.exists() for p in figures) and any(p.suffix == ".npz" for p in figures)


def errors(text: str) -> list[str]:
    with pytest.raises(StudyError) as info:
        parse_study(text, "s.toml")
    return info.value.messages


def test_probe_validation_errors_name_the_probe_and_line():
    extra = errors(STUDY.replace("fractions = [0.0, 1.0], n = 20", "fractions = [0.0, 1.0], n = 20, frobs = 3"))
    assert extra == [
        "s.toml:12: defaults.probes.0.frobs: Extra inputs are not permitted; allowed keys: name, "
        "null, blocks, units, selected, fractions, draws, n, bootstrap, level, cut, figures (got 3)"
    ]
    unfit = errors(STUDY.replace('{ name = "time-course", n = 10 }', '{ name = "fixed-points" }'))
    assert unfit == [
        "s.toml:13: defaults.probes.1.name: probe 'fixed-points' does not fit this run: "
        "fixed points need a recurrent network (got 'fixed-points')"
    ]
    touch = errors(STUDY + 'probes = [{ name = "receptive-field", fields = ["somatotopic"] }]\n')
    assert len(touch) == 1 and touch[0].startswith(
        "s.toml:18: runs.0.probes.0.name: probe 'receptive-field' does not fit this run: somatotopic fields need"
    )
    unknown = errors(STUDY.replace('name = "time-course"', 'name = "time-curse"'))
    assert len(unknown) == 1 and unknown[0].startswith("s.toml:13: defaults.probes.1.name: unknown probe 'time-curse'")
    planner_only = errors(
        STUDY.replace('architecture = { name = "feedforward" }\n', "").replace(
            "training = { trajectories = 150, epochs = 2, patience = 2 }\n", ""
        )
    )
    assert "needs a trained network" in planner_only[0]


def test_probes_do_not_change_the_run_key():
    with_probes = parse_study(STUDY, "s.toml").runs[0]
    without = parse_study(
        STUDY.replace("probes = [", "unused = [").split("unused")[0] + '\n[[runs]]\nlabel = "ff"\n', "s.toml"
    ).runs[0]
    assert with_probes.key == without.key and len(with_probes.probes) == 2


def test_probe_rows_round_trip_nan(tmp_path):
    from datetime import datetime, timezone

    from callosum.framework.store.db import connect
    from callosum.framework.probes import store

    engine = connect(f"sqlite:///{tmp_path / 'r.db'}")
    now = datetime.now(timezone.utc)
    columns = {
        "unit": np.array([0, -1]),
        "layer": np.array(["h1", ""]),
        "side": np.array(["all", ""]),
        "condition": np.array(["left", ""]),
        "step": np.array([3, 0]),
        "name": np.array(["pd", "x"]),
        "value": np.array([np.nan, 1.5]),
    }
    store.record_probe(
        engine, "run1", "p", "k1", {"a": 1}, columns=columns, artifacts=[], error=None, started_at=now, finished_at=now
    )
    back = store.frame(engine, ["run1"])
    assert back[["unit", "layer", "step", "name"]].values.tolist() == [[0, "h1", 3, "pd"], [-1, "", 0, "x"]]
    assert np.isnan(back["value"].iloc[0]) and back["value"].iloc[1] == 1.5
    with pytest.raises(ValueError, match="already finished"):
        store.record_probe(
            engine,
            "run1",
            "p",
            "k1",
            {"a": 1},
            columns=columns,
            artifacts=[],
            error=None,
            started_at=now,
            finished_at=now,
        )


def test_probe_study_reuses_the_tables_trained_networks():
    """studies/probes/probes.toml names the very trainings of Table 1 and Table 2 (seeds
    0-2): the trained-network cache is keyed by everything but the evaluation (and probes)."""
    from pathlib import Path

    from callosum.framework.study import load_study

    studies = Path(__file__).resolve().parents[1] / "studies"
    probes = load_study(studies / "probes" / "probes.toml").runs
    tables = [
        s for name in ("table1", "table2") for s in load_study(studies / "tables" / f"{name}.toml").runs if s.seed < 3
    ]
    trained = lambda s: {k: v for k, v in s.resolved().items() if k != "evaluation"}  # noqa: E731
    known = [trained(s) for s in tables]
    assert len(probes) == 12 and all(p.probes for p in probes) and {p.seed for p in probes} == {0, 1, 2}
    for spec in probes:
        assert trained(spec) in known, spec.label


def test_readers_find_no_probes_in_a_database_without_the_tables(tmp_path):
    from sqlalchemy import create_engine

    from callosum.framework.probes import store

    engine = create_engine(f"sqlite:///{tmp_path / 'old.db'}")  # e.g. written before the probe tables
    assert store.frame(engine, ["r"]).empty and store.finished(engine, ["r"]) == set()
    assert store.probe_runs(engine, ["r"]).empty and store.artifacts(engine, "r", "k") == []
    assert not (tmp_path / "old.db").exists() or not store._readable(engine)  # nothing was created


RECURRENT = """\
name = "probe-recurrent"

[defaults]
body = { name = "two-arm-planar" }
planner = { name = "nf1" }
task = { name = "dual" }
architecture = { name = "fully-segregated", hidden = 6 }
training = { trajectories = 60, target = "delta", epochs = 1, patience = 1, sequence = { batch = 16, settle = 3 } }
evaluation = { n = 20, record = 0, subset = "visual" }

[[runs]]
label = "dual, fully segregated"
probes = [
  { name = "fixed-points", problems = 2, inits = 32, iterations = 800 },
  { name = "preferred-direction", grid = 2, repeats = 2, steps = 8, shuffles = 20, bootstrap = 10, conditions = ["left", "symmetric"] },
  { name = "receptive-field", postures = 1, arc = 8, grid = 3, repeats = 2, shuffles = 20 },
  { name = "lesion", blocks = ["left->right", "right->left"], fractions = [0.0, 1.0], n = 10 },
]
"""


def test_probes_on_a_trained_recurrent_segregated_net(tmp_path, monkeypatch):
    """The recurrent path through the runner: settle steps, saved weights, every probe finishing."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "r.toml").write_text(RECURRENT)
    ran = invoke("run", "r.toml")
    assert ran.exit_code == 0, ran.output
    tidy = results.probes("probe-recurrent", db=DB)
    from callosum.framework.store.db import connect
    from callosum.framework.probes import store

    statuses = store.probe_runs(connect(DB), set(tidy["run"]))
    assert statuses["status"].tolist() == ["finished"] * 4, statuses["error"].dropna().tolist()
    assert set(tidy["probe"]) == {"fixed-points", "preferred-direction", "receptive-field", "lesion"}
    assert set(tidy[tidy.unit >= 0]["side"]) == {"left", "right"}
    stable = tidy[(tidy.probe == "fixed-points") & (tidy.name == "n_stable") & (tidy.condition == "withheld")]
    assert (stable["value"] >= 1).all()  # a logistic net held at a posture settles somewhere
    assert "bimodal_fraction" in set(tidy[tidy.probe == "receptive-field"]["name"])

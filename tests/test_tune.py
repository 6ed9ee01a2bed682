"""``callosum tune``: a study's ``[tune]`` ranges searched as an optuna study, on the tune
stream only, each trial an ordinary run in the results database; the optuna study stored
beside it and resumed; the best trial printed as TOML a table's run can cite."""

from __future__ import annotations

import json
import textwrap
import tomllib
from pathlib import Path

import optuna
import pytest
from sqlalchemy import create_engine, make_url, text
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.store import results
from callosum.framework.study import StudyError, load_study
from callosum.framework.tune import journal_path, open_storage
from callosum.framework.tune.search import TrialSeeded, sampler_seed

from helpers import outcome_lines

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SEARCH = """\
name = "tiny_search"
seed = 3

[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
evaluation = { n = 8, record = 0, strict = false, stream = "tune" }

[[runs]]
label = "net"
architecture = { name = "feedforward", hidden = [6, 5] }
training = { trajectories = 60, epochs = 1, batch_size = 256 }

[tune]
metric = "reached"
direction = "maximize"

[tune.space]
training.lr = { low = 1e-4, high = 1e-2, log = true }
training.epochs = { low = 1, high = 2 }
"""


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


def write(folder: Path, body: str, name: str = "tiny_search.toml") -> Path:
    path = folder / name
    path.write_text(textwrap.dedent(body))
    return path


def tune(path: Path, url: str, *args: str):
    return invoke("tune", str(path), "--db", url, "--artifacts", str(path.parent / "runs"), *args)


def stored(url: str, name: str = "tiny_search") -> list[optuna.trial.FrozenTrial]:
    """The trials of the optuna study of ``name`` beside results database ``url``."""
    storage, _ = open_storage(url, name)
    return optuna.load_study(study_name=name, storage=storage).get_trials(deepcopy=False)


# ------------------------------------------------------------------ end to end


def test_trials_run_as_ordinary_runs_are_stored_and_resume(tmp_path, db_url):
    path = write(tmp_path, SEARCH)
    first = tune(path, db_url, "--trials", "2")
    assert first.exit_code == 0, first.output
    assert [line.split(":")[0] for line in outcome_lines(first.output) if line.startswith("trial ")] == [
        "trial 0",
        "trial 1",
    ]
    if make_url(db_url).get_backend_name() == "sqlite":
        assert journal_path(Path(make_url(db_url).database), "tiny_search").is_file()
    else:  # optuna's tables in a schema of their own, beside the results database's
        engine = create_engine(db_url)
        with engine.connect() as conn:
            schemas = conn.execute(text("SELECT schema_name FROM information_schema.schemata")).scalars().all()
        engine.dispose()
        assert "optuna" in schemas

    trials = stored(db_url)
    assert [t.state for t in trials] == [optuna.trial.TrialState.COMPLETE] * 2
    runs = results.runs("tiny_search", db=db_url).set_index("label")
    assert sorted(runs.index) == ["trial 0: net", "trial 1: net"]
    for trial in trials:  # each trial's values are its run's config, and its objective the run's metric
        run = runs.loc[f"trial {trial.number}: net"]
        assert run["status"] == "finished" and run["run"] == trial.user_attrs["runs"][0]
        assert float(run["training.lr"]) == pytest.approx(trial.params["training.lr"])
        assert int(run["training.epochs"]) == trial.params["training.epochs"]
        frame = results.metrics("tiny_search", db=db_url)
        mine = frame[(frame["run"] == run["run"]) & (frame["name"] == "reached")]
        assert trial.value == pytest.approx(float(mine["value"].iloc[-1]))

    again = tune(path, db_url, "--trials", "1")  # a second call adds a trial to the same study
    assert again.exit_code == 0, again.output
    assert [t.number for t in stored(db_url)] == [0, 1, 2]
    assert len(results.runs("tiny_search", db=db_url)) == 3  # every trial's runs are the study's

    best = tune(path, db_url, "--best")
    assert best.exit_code == 0, best.output
    pasted = tomllib.loads(best.stdout)
    chosen = max(stored(db_url), key=lambda t: (t.value, -t.number))
    assert pasted["recipe"] == {"tune": "tiny_search", "trial": chosen.number}
    assert pasted["training"] == {"lr": chosen.params["training.lr"], "epochs": chosen.params["training.epochs"]}

    # the lines pasted into a run: it cites the trial, and keeps the trial's run key
    table = (
        SEARCH.split("[tune]")[0]
        .replace('name = "tiny_search"', 'name = "table"')
        .replace(
            "training = { trajectories = 60, epochs = 1, batch_size = 256 }",
            "training.trajectories = 60\ntraining.batch_size = 256\n" + best.stdout,
        )
    )
    (run_spec,) = load_study(write(tmp_path, table, "table.toml")).runs
    assert run_spec.recipe is not None and run_spec.recipe.trial == chosen.number
    assert run_spec.key == chosen.user_attrs["runs"][0]
    table_path = tmp_path / "table.toml"
    ran = invoke("run", str(table_path), "--db", db_url, "--artifacts", str(tmp_path / "runs"))
    assert ran.exit_code == 0, ran.output  # its provenance names the trial
    engine = create_engine(db_url)
    with engine.connect() as conn:
        (said,) = conn.execute(
            text("SELECT provenance FROM runs WHERE key = :k AND label = 'net'"), {"k": run_spec.key}
        )
    engine.dispose()
    assert json.loads(said[0])["recipe"] == {"tune": "tiny_search", "trial": chosen.number}


def test_a_metric_no_run_records_stops_the_search_at_tune_metric(tmp_path):
    path = write(tmp_path, SEARCH.replace('metric = "reached"', 'metric = "reachd"'))
    out = tune(path, f"sqlite:///{tmp_path / 'results.db'}", "--trials", "2")
    assert out.exit_code == 2
    assert outcome_lines(out.output)[-1].startswith(f"{path}:16: tune.metric: run "), out.output
    assert "records no metric 'reachd'" in out.output and "Traceback" not in out.output


# ------------------------------------------------------------------ refusals


@pytest.mark.parametrize(
    "old, new, line",
    [
        ('stream = "tune"', 'stream = "test"', "8: defaults.evaluation.stream: "),
        (', stream = "tune"', "", "15: tune: "),  # the default stream is the test stream
    ],
)
def test_the_test_stream_is_refused_in_one_line(tmp_path, old, new, line):
    path = write(tmp_path, SEARCH.replace(old, new))
    url = f"sqlite:///{tmp_path / 'results.db'}"
    out = tune(path, url, "--trials", "1")
    assert out.exit_code == 2 and "Traceback" not in out.output
    (said,) = outcome_lines(out.output)
    assert said.startswith(f"{path}:{line}") and "tune stream only" in said, said
    assert not (tmp_path / "results.db").exists() and not journal_path(tmp_path / "results.db", "tiny_search").exists()
    assert invoke("validate", str(path)).exit_code == 2  # the study file itself is refused


@pytest.mark.parametrize(
    "space, message",
    [
        ("training.lr = { low = 2.0, high = 1.0 }", "20: tune.space.training.lr: low must be below high"),
        (
            "training.lr = { low = 0.0, high = 1.0, log = true }",
            "20: tune.space.training.lr: a log range needs low > 0",
        ),
        ("training.lr = { lo = 1e-4, high = 1e-2 }", "20: tune.space.training.lr.lo: Extra inputs are not permitted"),
        ("training.lr = 0.01", "20: tune.space.training.lr: expected a range"),
        ('"training.lr" = { choices = [] }', "20: tune.space.training.lr.choices: List should have at least 1 item"),
        (
            "training.batch_size = { low = 64, high = 256, step = 0.5 }",
            "20: tune.space.training.batch_size: an integer range",
        ),
        ("evaluation.n = { low = 5, high = 9 }", "20: tune.space.evaluation.n: a search varies how a run is trained"),
    ],
)
def test_a_bad_range_is_a_located_error(tmp_path, space, message):
    body = SEARCH.replace("training.lr = { low = 1e-4, high = 1e-2, log = true }", space)
    path = write(tmp_path, body)
    with pytest.raises(StudyError) as info:
        load_study(path)
    assert any(m.startswith(f"{path}:{message}") for m in info.value.messages), info.value.messages


@pytest.mark.parametrize(
    "space, message",
    [
        (
            "training.lr = { low = -1e-3, high = 1e-2 }",
            "20: tune.space.training.lr.low: Input should be greater than 0",
        ),
        ("training.lrr = { low = 1e-4, high = 1e-2 }", "20: tune.space.training.lrr.low: "),
        ('planner.name = { choices = ["nf1", "nf2"] }', "20: tune.space.planner.name.choices.1: "),
    ],
)
def test_a_range_no_run_can_take_is_located_before_any_trial(tmp_path, space, message):
    path = write(tmp_path, SEARCH.replace("training.lr = { low = 1e-4, high = 1e-2, log = true }", space))
    assert invoke("validate", str(path)).exit_code == 0  # the table's shape is fine
    out = tune(path, f"sqlite:///{tmp_path / 'results.db'}", "--trials", "1")
    assert out.exit_code == 2 and "Traceback" not in out.output
    assert any(line.startswith(f"{path}:{message}") for line in outcome_lines(out.output)), out.output
    assert not (tmp_path / "runs").exists()  # nothing ran


def test_tune_runs_names_known_labels_and_a_study_without_tune_is_refused(tmp_path):
    path = write(tmp_path, SEARCH.replace('direction = "maximize"', 'direction = "maximize"\nruns = ["nett"]'))
    with pytest.raises(StudyError) as info:
        load_study(path)
    assert info.value.messages == [
        f"{path}:18: tune.runs.0: no run of the study has this label (its labels: 'net') (got 'nett')"
    ]
    plain = write(tmp_path, SEARCH.split("[tune]")[0], "plain.toml")
    out = tune(plain, f"sqlite:///{tmp_path / 'results.db'}", "--trials", "1")
    assert out.exit_code == 2 and outcome_lines(out.output) == [
        f"{plain}: no [tune] table: nothing to search (docs/tutorials/tune-a-recipe.md says how to write one)"
    ]


# ------------------------------------------------------------------ the sampler


def _search(seed: int, trials: int, storage=None, name: str = "s") -> list[dict]:
    storage = storage or optuna.storages.InMemoryStorage()
    study = optuna.create_study(storage=storage, study_name=name, sampler=TrialSeeded(seed), load_if_exists=True)
    for _ in range(trials):
        trial = study.ask()
        x, n = trial.suggest_float("x", 1e-4, 1e-1, log=True), trial.suggest_int("n", 1, 9)
        study.tell(trial, -((x - 0.01) ** 2) - n)
    return [t.params for t in study.get_trials(deepcopy=False)]


def test_the_same_seed_proposes_the_same_trials_and_a_resumed_search_goes_on_alike():
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    once = _search(3, 12)  # past TPE's 10 random start-up trials
    assert _search(3, 12) == once
    assert _search(4, 12) != once
    storage = optuna.storages.InMemoryStorage()
    _search(3, 7, storage)
    assert _search(3, 5, storage) == once  # a new process (a new sampler) on the same storage
    assert sampler_seed(3, 0) != sampler_seed(3, 1) != sampler_seed(4, 1)

"""``--set KEY=VALUE`` overrides: applied to every run, validated like the file, part of
the resolved config (and so of the run key)."""

from __future__ import annotations


import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.study import StudyError, parse_study

NETS = """\
name = "nets"
seed = 1

[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
architecture = { name = "feedforward" }
training = { trajectories = 200, epochs = 3 }

[[runs]]
label = "small"

[[runs]]
label = "wide"
seed = 2
architecture = { name = "feedforward", hidden = [40, 40] }
training = { epochs = 7 }

[[runs]]
label = "planner only"
architecture = {}
"""


def nets(*sets: str):
    text = NETS.replace("architecture = {}\n", "").replace('[[runs]]\nlabel = "planner only"\n', "")
    return parse_study(text, "nets.toml", overrides=sets)


def test_overrides_every_run_over_the_file_and_enter_the_key() -> None:
    plain = nets()
    study = nets("training.epochs=5", "architecture.hidden=[32, 32]")
    assert [s.training.epochs for s in study.runs] == [5, 5]
    assert [s.architecture.params["hidden"] for s in study.runs] == [[32, 32], [32, 32]]
    assert study.runs[0].resolved()["training"]["epochs"] == 5  # recorded in the run's config
    assert {s.key for s in study.runs}.isdisjoint({s.key for s in plain.runs})
    assert [s.key for s in nets("training.epochs=3").runs][0] == plain.runs[0].key  # same config, same key


def test_override_values_are_toml_or_bare_words() -> None:
    study = nets("planner.name=straight-line", 'label="x"', "training.target=delta", "body.name=two-arm-planar")
    assert {s.planner.name for s in study.runs} == {"straight-line"}
    assert [s.label for s in study.runs] == ["x", "x"] and [s.seed for s in study.runs] == [1, 2]
    assert {s.training.target for s in study.runs} == {"delta"}


@pytest.mark.parametrize(
    "pair, message",
    [
        ("training.epochs=-1", "--set training.epochs=-1: Input should be greater than 0 (got -1)"),
        ("training.epochz=5", "--set training.epochz=5: Extra inputs are not permitted"),
        ("architecture.hidden=[32]", "--set architecture.hidden=[32]: "),
        ("planner.name=nf9", "--set planner.name=nf9: unknown planner 'nf9'"),
        ("training", "--set training: expected KEY=VALUE"),
        ("body.name.x=1", "--set body.name.x=1: cannot set a key inside a value that is not a table"),
    ],
)
def test_a_bad_override_is_named(pair: str, message: str) -> None:
    with pytest.raises(StudyError) as info:
        nets(pair)
    assert any(m.startswith(message) for m in info.value.messages), info.value.messages


def test_training_overrides_skip_planner_runs_but_not_all() -> None:
    planner_only = NETS.split('architecture = { name = "feedforward" }\ntraining')[0].replace(
        'planner = { name = "nf1" }\n', 'planner = { name = "nf1" }\n[[runs]]\n'
    )
    with pytest.raises(StudyError, match="--set training.epochs=5: no run of the study trains a network"):
        parse_study(planner_only, "p.toml", overrides=["training.epochs=5"])


def test_overrides_that_make_runs_equal_are_duplicates() -> None:
    with pytest.raises(StudyError, match="duplicate run: .* after --set"):
        nets("seed=9", "training.epochs=5", "architecture.hidden=[32, 32]")


def test_a_sweep_of_the_overridden_key_is_dropped() -> None:
    text = NETS.split("\n[[runs]]")[0] + '\n[[runs]]\nlabel = "s"\n[sweep]\n"training.epochs" = [1, 2]\n'
    assert len(parse_study(text, "s.toml").runs) == 2
    assert [s.training.epochs for s in parse_study(text, "s.toml", overrides=["training.epochs=4"]).runs] == [4]


def test_cli_validate_and_run_take_set(tmp_path, monkeypatch) -> None:
    from test_cli import STUDY

    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(STUDY)
    bad = CliRunner().invoke(app, ["validate", "tiny.toml", "--set", "evaluation.n=-1"])
    assert bad.exit_code == 2 and "--set evaluation.n=-1: Input should be greater than 0" in bad.output
    assert "Traceback" not in bad.output and not (tmp_path / "results.db").exists()
    ok = CliRunner().invoke(app, ["run", "tiny.toml", "--set", "evaluation.n=6", "--set", "evaluation.record=0"])
    assert ok.exit_code == 0, ok.output
    from callosum.framework.store import results

    frame = results.runs("tiny", db="sqlite:///results.db")
    assert frame["evaluation.n"].tolist() == [6, 6] and frame["evaluation.record"].tolist() == [0, 0]
    shown = CliRunner().invoke(app, ["show", frame.iloc[0, 0]])
    assert "evaluation.n = 6" in shown.output

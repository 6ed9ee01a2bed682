"""Discoverable configuration: component config fields from their pydantic models."""

from __future__ import annotations

from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.configs import TrainingConfig
from callosum.framework.plugin_docs import config_fields
from callosum.framework.study import EvaluationConfig


def invoke(*args: str):
    return CliRunner().invoke(app, list(args), env={"COLUMNS": "200"})


def test_fields_carry_type_default_bounds_and_description() -> None:
    fields = {f.name: f for f in config_fields(TrainingConfig)}
    assert (fields["epochs"].type, fields["epochs"].default, fields["epochs"].bounds) == ("int", "30", "> 0")
    assert fields["momentum"].bounds == "≥ 0, < 1" and fields["target"].type == '"gradient" | "delta"'
    assert "divided by" in fields["loss_floor"].description
    assert fields["sequence.relabel.rounds"].default == "2"  # nested models, dotted
    chain = {f.name: f for f in config_fields(EvaluationConfig)}["chain"]
    assert (chain.type, chain.default, chain.bounds) == ("int | None", "null", "≥ 2")  # bounds inside Optional


def test_plugins_name_prints_one_components_fields() -> None:
    out = invoke("plugins", "dask")
    assert out.exit_code == 0, out.output
    assert "executor dask" in out.output and "threads_per_worker" in out.output and "≥ 1" in out.output
    assert "nf1" not in out.output
    ff = invoke("plugins", "feedforward")
    assert "list[int, int]" in ff.output and "[16, 16]" in ff.output  # brackets are text, not markup


def test_plugins_docs_prints_every_components_fields() -> None:
    out = invoke("plugins", "--docs")
    assert out.exit_code == 0
    assert "planner nf1" in out.output and "architecture recurrent" in out.output
    assert "run table training" in out.output and "callosum_bodies" in out.output


def test_unknown_component_name_suggests_the_closest() -> None:
    out = invoke("plugins", "feedfwd")
    assert out.exit_code == 2 and "no component named 'feedfwd'; did you mean feedforward?" in out.output


def test_unknown_key_lists_the_tables_keys_closest_first(tmp_path) -> None:
    (tmp_path / "s.toml").write_text(
        'name = "s"\n[defaults]\nbody = { name = "two-arm-planar" }\n'
        'task = { name = "posture-to-posture" }\nplanner = { name = "nf1", etta = 2 }\n'
        "evaluation = { nn = 5 }\n"
    )
    out = invoke("validate", str(tmp_path / "s.toml"))
    assert out.exit_code == 2
    assert "s.toml:5: defaults.planner.etta: Extra inputs are not permitted; allowed keys: eta, name" in out.output
    assert "s.toml:6: defaults.evaluation.nn: Extra inputs are not permitted; allowed keys: n, " in out.output

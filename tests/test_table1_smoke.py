"""A one-minute Table 1: tiny teacher set, one seed, through the real study pipeline."""

from __future__ import annotations

from typer.testing import CliRunner

from framework import results
from framework.cli import app

STUDY = """\
name = "table1-smoke"
seed = 0

[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
evaluation = { n = 3000, record = 3 }

[[runs]]
label = "feedforward"
planner = { name = "nf1" }
architecture = { name = "feedforward" }
training = { trajectories = 1500, epochs = 8, patience = 8, goal_samples = 4 }

[[runs]]
label = "straight line"
planner = { name = "straight-line" }

[reference.feedforward]
reached = 0.975
"""


def test_table1_smoke(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "smoke.toml").write_text(STUDY)
    run = CliRunner().invoke(app, ["run", "smoke.toml"])
    assert run.exit_code == 0, run.output
    tidy = results.metrics("table1-smoke", db="sqlite:///results.db")
    net = tidy[tidy.label == "feedforward"]
    val = net[net.name == "val_loss"].sort_values("step")["value"].to_numpy()
    assert len(val) == 8 and val[-1] < 0.5 * val[0]  # training lowers the loss
    rate = lambda label, name: float(tidy[(tidy.label == label) & (tidy.name == name)]["value"].iloc[0])
    assert rate("feedforward", "colliding") < rate("straight line", "colliding")
    assert rate("feedforward", "reached") > 0.3
    kinds = set(results.runs("table1-smoke", db="sqlite:///results.db")["key"])
    weights = [p for k in kinds for p in results.artifacts(k, db="sqlite:///results.db", name="weights")]
    assert len(weights) == 1 and weights[0].stat().st_size < 40_000
    table = CliRunner().invoke(app, ["results", "table1-smoke"])
    assert "dissertation" in table.output and "97.5" in table.output

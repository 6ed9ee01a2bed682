"""A one-minute Table 1: tiny teacher set, one seed, through the real study pipeline."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from callosum.framework.store import results
from callosum.framework.cli import app
from callosum.framework.drive.scoring import OUTCOMES

pytestmark = pytest.mark.slow  # a smoke reproduction (deselect with -m 'not slow')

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
    # ... and not by standing still: its trajectories end far nearer their goals than they start
    assert rate("feedforward", "final_goal_error_deg") < 15.0 < rate("straight line", "mean_steps")
    kinds = set(results.runs("table1-smoke", db="sqlite:///results.db")["run"])
    weights = [p for k in kinds for p in results.artifacts(k, db="sqlite:///results.db", name="weights")]
    assert len(weights) == 1 and weights[0].stat().st_size < 40_000
    table = CliRunner().invoke(app, ["results", "table1-smoke"])
    assert "dissertation" in table.output and "97.5" in table.output

    # anyone can score the trained network on problems of their own
    (key,) = [k for k in kinds if results.artifacts(k, db="sqlite:///results.db", name="weights")]
    start = np.array([[90, 180, 90, 180], [100, 60, 110, 110]], dtype=float)
    goal = np.array([[120, 150, 120, 150], [110, 110, 100, 60]], dtype=float)
    np.savez(tmp_path / "p.npz", start=start, goal=goal)
    ev = CliRunner().invoke(app, ["evaluate", key[:10], "--problems", "p.npz", "--out", "e.npz"])
    assert ev.exit_code == 0, ev.output
    with np.load(tmp_path / "e.npz") as data:
        assert data["trajectories"].shape[0] == 2 and set(data["outcome"]) <= set(OUTCOMES)
        np.testing.assert_array_equal(data["trajectories"][:, 0], start)
    planner_key = (kinds - {key}).pop()
    bad = CliRunner().invoke(app, ["evaluate", planner_key, "--problems", "p.npz", "--out", "x.npz"])
    assert bad.exit_code == 2 and "trained no network" in bad.output

    # the recording carries the hidden units too, and rerun accepts it
    (rrd,) = results.artifacts(key, db="sqlite:///results.db", name="rollouts")
    cli = Path(sys.executable).parent / "rerun"
    if cli.exists():
        assert subprocess.run([str(cli), "rrd", "verify", str(rrd)], capture_output=True).returncode == 0
    from rerun.chunk import RrdReader

    paths = {str(chunk.entity_path) for chunk in RrdReader(str(rrd)).stream()}
    assert any("/activations/h1/" in p for p in paths) and any("/activations/h2/" in p for p in paths)


RECIPE = """\
name = "table1-recipe-smoke"
seed = 0

[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
evaluation = { n = 2000, record = 0 }

[[runs]]
label = "feedforward"
planner = { name = "nf1" }
architecture = { name = "feedforward" }
training = { trajectories = 20000, loss_floor = 10.0, goal_samples = 16, epochs = 15, patience = 15 }

[[runs]]
label = "straight line"
planner = { name = "straight-line" }
"""


def test_the_table1_recipe_reaches_well_above_the_straight_line(tmp_path, monkeypatch):
    """Table 1's p2p recipe (studies/tables/table1.toml) on under half its teacher set and a third
    of its epochs (about 2 CPU minutes): the network already reaches far more goals than
    the straight line and collides far less, on 2,000 novel tasks of the test stream."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "recipe.toml").write_text(RECIPE)
    run = CliRunner().invoke(app, ["run", "recipe.toml"])
    assert run.exit_code == 0, run.output
    tidy = results.metrics("table1-recipe-smoke", db="sqlite:///results.db")
    rate = lambda label, name: float(tidy[(tidy.label == label) & (tidy.name == name)]["value"].iloc[0])
    assert rate("feedforward", "reached") > rate("straight line", "reached") + 0.10
    assert rate("feedforward", "colliding") < 0.5 * rate("straight line", "colliding")

"""A one-minute Table 2: tiny teacher sets, every architecture, through the real pipeline:
BPTT training, settle + closed-loop rollouts, the dual task's two halves from one
trained network, and the commissural lesion."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from callosum.framework.store import results
from callosum.framework.cli import app

pytestmark = pytest.mark.slow  # a smoke reproduction (deselect with -m 'not slow')

DB = "sqlite:///results.db"
STUDY = """\
name = "table2-smoke"

[defaults]
body = { name = "two-arm-planar" }
planner = { name = "nf1" }
task = { name = "visual-target", targets = "one-or-two" }
evaluation = { n = 100, record = 2 }
training = { trajectories = 200, target = "delta", epochs = 3, patience = 3, lr = 0.01, sequence = { batch = 16, settle = 4 } }

[[runs]]
label = "recurrent"
architecture = { name = "recurrent" }

[[runs]]
label = "partially"
architecture = { name = "partially-segregated", detach_commissure = true }

[[runs]]
label = "fully"
architecture = { name = "fully-segregated" }

[[runs]]
label = "fully, commissure lesioned"
architecture = { name = "fully-segregated" }
evaluation = { lesion = ["left->right", "right->left"] }

[[runs]]
label = "dual, visual half"
task = { name = "dual" }
architecture = { name = "recurrent" }
evaluation = { subset = "visual" }

[[runs]]
label = "dual, touch half"
task = { name = "dual" }
architecture = { name = "recurrent" }
evaluation = { subset = "touch" }

[reference.fully]
reached = 0.9525
"""


def test_table2_smoke(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "smoke.toml").write_text(STUDY)
    run = CliRunner().invoke(app, ["run", "smoke.toml"])
    assert run.exit_code == 0, run.output
    tidy = results.metrics("table2-smoke", db=DB)
    value = lambda label, name: float(tidy[(tidy.label == label) & (tidy.name == name)]["value"].iloc[0])  # noqa: E731
    for label in ("recurrent", "partially", "fully", "dual, visual half"):
        val = tidy[(tidy.label == label) & (tidy.name == "val_loss")].sort_values("step")["value"].to_numpy()
        assert len(val) == 3 and val[-1] < val[0], label  # training through time lowers the loss
    # the lesioned row scores the very network the intact row trained (cached, not retrained)
    assert value("fully, commissure lesioned", "train_seconds") == value("fully", "train_seconds")
    assert value("dual, touch half", "train_seconds") == value("dual, visual half", "train_seconds")
    assert value("fully", "parameters") == value("fully, commissure lesioned", "parameters")
    # cutting the commissure changes what the same network does: its mean movement vector
    # (the "arms fold" statistic) moves by far more than round-off. The smoke network is
    # trained too briefly to reach, so movement, not the reached rate, is what can differ.
    lesioned = np.array([value("fully, commissure lesioned", f"mean_step_theta{j}") for j in range(1, 5)])
    intact = np.array([value("fully", f"mean_step_theta{j}") for j in range(1, 5)])
    assert np.isfinite(lesioned).all() and np.linalg.norm(lesioned - intact) > 0.02
    table = CliRunner().invoke(app, ["results", "table2-smoke"])
    assert table.exit_code == 0 and "95.2" in table.output


def test_dual_halves_are_scored_on_their_own_problems(body):
    from callosum.framework.drive.protocol import evaluation_problems
    from callosum.framework.study import parse_study

    study = parse_study(STUDY, "smoke.toml")
    visual, touch = (s for s in study.runs if s.label.startswith("dual"))
    task = visual.component("task")
    a, b = evaluation_problems(visual, body, task), evaluation_problems(touch, body, task)
    assert len(a["start"]) == len(b["start"]) == 100
    assert not task.is_touch(a).any() and task.is_touch(b).all()

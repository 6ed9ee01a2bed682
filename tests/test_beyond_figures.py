"""The "Beyond the dissertation" figures (docs/results/beyond.md) from a tiny study: the outcome bars with
a dot per seed (``callosum plot STUDY outcomes``), the gate-against-clearance curves of
``callosum report modular-gate --figure`` (with the probe's danger and binned rows) and the
units-per-class bars of ``callosum report bilateral-search --figure``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.store import results
from helpers import report

PNG = b"\x89PNG\r\n\x1a\n"
STUDY = """\
name = "beyond"

[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
evaluation = { n = 12, record = 0 }

[[runs]]
label = "straight line"
planner = { name = "straight-line" }

[[runs]]
label = "modular, clearance-trained"
training = { trajectories = 40, epochs = 1, goal_samples = 2 }
architecture = { name = "modular", frozen_goal = false, goal_hidden = 3, avoid = 6, gate = 3, clearance_weight = 1.0 }
probes = [
  { name = "gate-clearance", n = 8, figures = false, min_steps = 2 },
  { name = "bimanual", grid = 2, directions = 2, shuffles = 10 },
]

[sweep]
seed = [0, 1]
"""


@pytest.fixture(scope="module")
def db(run_study) -> str:
    return run_study("beyond", STUDY)


def _png(path: Path) -> None:
    from matplotlib.image import imread

    assert path.read_bytes()[:8] == PNG
    image = imread(str(path))
    assert image.shape[0] > 100 and image.shape[1] > 100 and np.ptp(image[..., :3]) > 0


def test_outcome_bars_get_a_dot_per_seed(db, tmp_path):
    from callosum.framework.figures.outcomes import outcomes

    runs = results.run_values("beyond", db=db)
    assert set(runs.seed) == {0, 1} and set(runs.groupby("group").run.nunique()) == {2}
    fig = outcomes(results.grouped("beyond", db=db), runs=runs, metrics=("reached", "colliding"))
    from matplotlib.collections import PathCollection

    dots = [c for ax in fig.axes for c in ax.collections if isinstance(c, PathCollection)]
    assert [len(c.get_offsets()) for c in dots] == [2, 2, 2, 2]  # 2 groups × 2 panels, a dot per seed
    reached = np.concatenate([c.get_offsets()[:, 0] for c in fig.axes[0].collections if isinstance(c, PathCollection)])
    np.testing.assert_allclose(sorted(reached), sorted(100 * runs[runs.metric == "reached"].value))
    out = tmp_path / "outcomes.png"
    done = CliRunner().invoke(app, ["plot", "beyond", "outcomes", "--out", str(out), "--db", db])
    assert done.exit_code == 0, done.output
    _png(out)


def test_gate_clearance_report_and_figure(db, tmp_path):
    df = results.probes("beyond", probe="gate-clearance", db=db)
    pop = df[df.unit == -1]
    assert {"danger_r", "gate_danger_r", "pearson_r"} <= set(pop.name)
    binned = pop[pop.condition == "binned"]
    assert set(binned.name) == {"bin_clearance", "gate_by_clearance", "danger_by_clearance", "bin_samples"}
    assert sorted(set(binned.step)) == list(range(10))
    samples = pop[pop.name == "samples"].set_index("run").value
    per_bin = binned[binned.name == "bin_samples"].groupby("run").value.sum()
    pd.testing.assert_series_equal(per_bin.sort_index(), samples.sort_index(), check_names=False)
    out = tmp_path / "gate.png"
    text = report("modular-gate", "--db", db, "--study", "beyond", "--figure", str(out))
    assert "danger_r" in text and "modular, clearance-trained" in text and "gate_by_clearance" not in text
    _png(out)


def test_bilateral_figure(db, tmp_path):
    out = tmp_path / "bilateral.png"
    text = report("bilateral-search", "--db", db, "--study", "beyond", "--figure", str(out))
    assert text.count("| modular, clearance-trained |") == 2
    _png(out)


def test_stopped_short_report_measures_the_resting_distance(db):
    """callosum report stopped-short: a reached trajectory rests within the task's tolerance
    on every joint, a stopped one outside it on some joint; one line per network."""
    from callosum.framework.reports.stopped_short import resting_error

    runs = results.runs("beyond", db=db)
    key = runs.loc[runs.label == "modular, clearance-trained", "run"].iloc[0]
    share, stopped, reached = resting_error(key, "beyond", 60, db)
    assert 0.0 <= share <= 1.0 and len(stopped) == round(share * 60)
    tolerance = results.run_spec(key, db=db, study="beyond").component("task").config.tolerance
    assert (reached <= tolerance).all() and (stopped > tolerance).all()
    text = report(
        "stopped-short", "--db", db, "--study", "beyond", "--label", "modular, clearance-trained", "--n", "30"
    )
    assert text.count("stopped ") == 2 and "resting max-joint error" in text

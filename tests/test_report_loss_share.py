"""callosum report loss-share: the loss shares it prints follow from the weights it names."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.reports.loss_share import loss_shares
from helpers import report as report_command

STUDY = """\
name = "share"

[defaults]
body = { name = "two-arm-planar" }
task = { name = "dual", visual = { targets = "one-or-two" } }
planner = { name = "nf1" }
architecture = { name = "recurrent", hidden = 8 }
evaluation = { n = 8, record = 0 }
training = { trajectories = 40, target = "delta", epochs = 1, patience = 1, sequence = { batch = 16 } }

[[runs]]
label = "plain"

[[runs]]
label = "plain"
evaluation = { subset = "touch" }

[[runs]]
label = "visual 3x"
training = { subset_weights = { visual = 3.0 } }

[[runs]]
label = "visual 3x, idle 4x"
training = { subset_weights = { visual = 3.0 }, sequence = { batch = 16, idle_weight = 4.0 } }
"""


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("share") / "share.toml"
    path.write_text(STUDY)
    return path


def _shares(report: Path, label: str) -> tuple[int, dict[str, tuple[float, float, float]]]:
    from callosum.framework.study import load_study

    spec = next(s for s in load_study(report).runs if s.label == label)
    return loss_shares(spec)


def test_unweighted_loss_follows_the_samples(report):
    _, shares = _shares(report, "plain")
    # every teacher step is 1° or less, under the 5° loss floor: every sample weighs alike
    for samples, loss, factor in shares.values():
        assert loss == pytest.approx(samples)
        assert factor == pytest.approx(1.0)
    assert sum(s for s, _, _ in shares.values()) == pytest.approx(1.0)


def test_subset_and_idle_weights_move_loss_to_the_visual_trials(report):
    _, plain = _shares(report, "plain")
    _, three = _shares(report, "visual 3x")
    _, idle = _shares(report, "visual 3x, idle 4x")
    v, t = plain["visual"][0], plain["touch"][0]
    assert three["visual"][1] == pytest.approx(3 * v / (3 * v + t))
    assert (three["visual"][2], three["touch"][2]) == (pytest.approx(3.0), pytest.approx(1.0))
    # the idle weight adds to one-target trials only (touch trials have no idle joint)
    assert three["visual"][1] < idle["visual"][1] < 1.0
    assert 3.0 < idle["visual"][2] < 12.0 and idle["touch"][2] == pytest.approx(1.0)
    assert idle["touch"][1] == pytest.approx(1 - idle["visual"][1])


def test_prints_one_block_per_training(report):
    lines = report_command("loss-share", str(report)).splitlines()
    heads = [line for line in lines if not line.startswith("  ")]
    assert len(heads) == 3  # the two "plain" runs differ only in evaluation: one training
    assert heads[0].startswith("plain (") and "teacher samples" in heads[0]
    assert sum("of the loss" in line for line in lines) == 6
    shares = [float(line.split(", ")[1].split("%")[0]) for line in lines if "of the loss" in line]
    assert all(line.endswith("x") for line in lines if "of the loss" in line)
    assert np.allclose(np.add.reduceat(shares, [0, 2, 4]), 100, atol=0.15)


def test_bad_study_is_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[[runs]]\nlabel = 3\n")
    done = CliRunner().invoke(app, ["report", "loss-share", str(bad)])
    assert done.exit_code == 2 and done.stdout == ""
    assert str(bad) in done.stderr and "Traceback" not in done.stderr

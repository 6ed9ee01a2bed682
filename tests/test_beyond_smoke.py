"""Smoke runs of the issue-14 studies (subcortical route and agenesis, layered net,
modular net with a gate): each real study file, shrunk to tiny teacher sets, one epoch, one seed and a few
dozen tasks, through the real pipeline (training, cached frozen base, lesions, probes)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.store import results
from helpers import report

pytestmark = pytest.mark.slow  # a smoke reproduction (deselect with -m 'not slow')

DB = "sqlite:///results.db"
STUDIES = Path(__file__).resolve().parent.parent / "studies" / "beyond"


def shrunk(name: str) -> str:
    """The study file with tiny sizes: every teacher set 60 trajectories, one epoch,
    40 tasks per row, seed 0 only, and for the recurrent nets short settles."""
    text = (STUDIES / f"{name}.toml").read_text()
    text = re.sub(r"trajectories = \d+", "trajectories = 60", text)
    text = re.sub(r"epochs = \d+", "epochs = 1", text)
    text = re.sub(r"n = \d+, record = \d+", "n = 40, record = 1", text)
    text = re.sub(r"sequence = \{ batch = \d+", "sequence = { batch = 16, settle = 3", text)
    text = re.sub(r"problems = \d+", "problems = 40", text)  # relabelling rounds
    text = re.sub(r"seed = \[[0-9, ]+\]", "seed = [0]", text)
    text = re.sub(r"\{ name = \"gate-clearance\" \}", '{ name = "gate-clearance", n = 20, figures = false }', text)
    return text.replace(f'name = "{name}"', f'name = "{name}-smoke"', 1)


def run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "study.toml").write_text(shrunk(name))
    out = CliRunner().invoke(app, ["run", "study.toml"])
    assert out.exit_code == 0, out.output
    tidy = results.metrics(f"{name}-smoke", db=DB)
    assert set(tidy.status) == {"finished"}
    return tidy


def value(tidy, label: str, name: str) -> float:
    return float(tidy[(tidy.label == label) & (tidy.name == name)]["value"].iloc[0])


def test_commissurotomy_smoke(tmp_path, monkeypatch):
    tidy = run(tmp_path, monkeypatch, "commissurotomy")
    for k in (2, 4, 8):
        intact = f"subcortical k={k}, intact"
        for lesioned in (f"subcortical k={k}, commissure cut", f"subcortical k={k}, both cut"):
            # each (k, seed) trains once: the lesioned rows score the intact row's network
            assert value(tidy, lesioned, "train_seconds") == value(tidy, intact, "train_seconds")
        assert value(tidy, intact, "parameters") == 1700 + 2 * 2 * 16 * k + k  # Fig. 16 + the route


def test_layered_smoke(tmp_path, monkeypatch):
    tidy = run(tmp_path, monkeypatch, "layered")
    top = "layered: frozen base + top 12+12 (712 parameters)"
    cut = "layered, top layer lesioned (t1->out, t2->out)"
    assert value(tidy, top, "parameters") == 712
    assert value(tidy, "monolithic feedforward 16+16 (Fig. 6, 708 parameters)", "parameters") == 708
    assert value(tidy, cut, "train_seconds") == value(tidy, top, "train_seconds")
    # the lesioned layered net is the base alone: it moves as the base run's net (to float32
    # round-off of the unit conversion, which closed-loop steps then carry on)
    base = "base: feedforward 4+4 on the straight line (frozen in the layered nets)"
    for j in range(1, 5):
        assert value(tidy, cut, f"mean_step_theta{j}") == pytest.approx(
            value(tidy, base, f"mean_step_theta{j}"), abs=1e-3
        )


def test_modular_smoke(tmp_path, monkeypatch):
    tidy = run(tmp_path, monkeypatch, "modular")
    assert value(tidy, "modular, frozen straight-line goal module (709 parameters)", "parameters") == 709
    assert value(tidy, "modular, all modules trained jointly (693 parameters)", "parameters") == 693
    frozen, joint = (
        "modular, frozen goal module, clearance-trained avoidance (747 parameters)",
        "modular, trained jointly, clearance-trained avoidance (731 parameters)",
    )
    assert value(tidy, frozen, "parameters") == 747 and value(tidy, joint, "parameters") == 731
    for cut in ("avoidance module cut (avoid->avoid_out)", "gate's danger input cut (danger->gate)"):
        lesioned = f"modular, frozen goal, clearance-trained avoidance, {cut}"
        assert value(tidy, lesioned, "train_seconds") == value(tidy, frozen, "train_seconds")
    gate = results.probes("modular-smoke", probe="gate-clearance", db=DB)
    assert set(gate.label) == {
        "modular, frozen straight-line goal module (709 parameters)",
        "modular, all modules trained jointly (693 parameters)",
        frozen,
        joint,
    }
    rows = gate[gate.name == "pearson_r"]
    assert len(rows) == 12 and np.all(np.abs(rows.value.dropna()) <= 1)  # 4 nets, each trained and its 2 nulls
    assert set(gate[gate.name == "danger_r"].label) == {frozen, joint}  # only the nets with a readout
    out = report("modular-gate", "--study", "modular-smoke", "--db", DB)
    assert all(f" {variant} " in out for variant in ("trained", "untrained", "shuffled"))  # the study's probe_nulls


def test_agenesis_smoke(tmp_path, monkeypatch):
    tidy = run(tmp_path, monkeypatch, "agenesis")
    for k in (2, 4, 8):
        intact, cut = f"no commissure, route k={k}, intact", f"no commissure, route k={k}, route cut"
        assert value(tidy, cut, "train_seconds") == value(tidy, intact, "train_seconds")
        assert value(tidy, intact, "parameters") == 1700 - 2 * 16 * 16 + 2 * 2 * 16 * k + k  # no commissure

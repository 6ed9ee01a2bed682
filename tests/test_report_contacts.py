"""reports/contacts.py on a tiny visual-target study: each colliding trial's first contact
lies inside its rollout, the figures are in range, and the report prints its lines."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

from callosum.framework.store import results

ROOT = Path(__file__).resolve().parent.parent
STUDY = """\
name = "contacts"

[defaults]
body = { name = "two-arm-planar" }
task = { name = "visual-target", targets = "one-or-two" }
planner = { name = "nf1" }
architecture = { name = "recurrent", hidden = 8 }
evaluation = { n = 12, record = 0 }
training = { trajectories = 60, target = "delta", epochs = 2, patience = 2, sequence = { batch = 16 } }

[[runs]]
label = "visual"
"""


@pytest.fixture(scope="module")
def db(run_study) -> str:
    return run_study("contacts", STUDY)


@pytest.fixture(scope="module")
def report():
    return runpy.run_path(str(ROOT / "reports" / "contacts.py"))


def test_first_contacts_lie_inside_the_colliding_rollouts(db, report):
    from callosum.framework.learn.bridges import load_network

    key = results.runs("contacts", db=db).run.iloc[0]
    c = report["first_contacts"](key, "contacts", 80, db)
    net = load_network(key, db=db, study="contacts")
    problems = report["tune_problems"](net, None, 80)
    assert len(problems["start"]) == 80
    n_colliding = len(c["pair"])
    assert n_colliding > 0  # an untrained net collides: the checks below are not vacuous
    assert ((c["along"] > 0) & (c["along"] <= 1)).all()  # never the start itself: tasks start clear
    assert (c["deviation"] >= 0).all() and np.isin(c["pair"], np.arange(6)).all()
    assert (c["teacher_clearance"] > 0).all()  # nf1's paths never touch
    assert np.isin(c["targets"], [1, 2]).all() and len(c["teacher_clearance_all"]) == 80
    lines = report["summary"](c, 80)
    assert lines[0].startswith(f"{n_colliding:,} colliding trials of 80")


def test_report_prints_its_lines(db, capsys, monkeypatch):
    monkeypatch.setattr(
        sys, "argv", ["contacts.py", "--db", db, "--study", "contacts", "--label", "visual", "--n", "30"]
    )
    runpy.run_path(str(ROOT / "reports" / "contacts.py"), run_name="__main__")
    text = capsys.readouterr().out
    assert "tune tasks (seed 7)" in text
    assert "colliding trial" in text

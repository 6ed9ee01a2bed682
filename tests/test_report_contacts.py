"""reports/contacts.py on test_report_idle_arm.py's tiny visual-target study: each colliding
trial's first contact lies inside its rollout, the figures are in range, and the report
prints its lines."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

from callosum.framework.store import results
from test_report_idle_arm import db  # noqa: F401  (the same tiny visual-target study, "idle")

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def report():
    return runpy.run_path(str(ROOT / "reports" / "contacts.py"))


def test_first_contacts_lie_inside_the_colliding_rollouts(db, report):
    key = results.runs("idle", db=db).run.iloc[0]
    c = report["first_contacts"](key, "idle", 80, db)
    n_colliding = len(c["pair"])
    assert n_colliding > 0  # an untrained net collides: the checks below are not vacuous
    assert ((c["along"] > 0) & (c["along"] <= 1)).all()  # never the start itself: tasks start clear
    assert (c["deviation"] >= 0).all() and np.isin(c["pair"], np.arange(6)).all()
    assert (c["teacher_clearance"] > 0).all()  # nf1's paths never touch
    assert np.isin(c["targets"], [1, 2]).all() and len(c["teacher_clearance_all"]) == 80
    lines = report["summary"](c, 80)
    assert lines[0].startswith(f"{n_colliding:,} colliding trials of 80")


def test_report_prints_its_lines(db, capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["contacts.py", "--db", db, "--study", "idle", "--label", "visual", "--n", "30"])
    runpy.run_path(str(ROOT / "reports" / "contacts.py"), run_name="__main__")
    text = capsys.readouterr().out
    assert "tune tasks (seed 7)" in text
    assert "colliding trial" in text

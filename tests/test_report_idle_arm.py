"""callosum report idle-arm on a tiny visual-target study: its per-trial reading of the final
hands agrees with the scorer, and the report prints its lines."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.framework.store import results
from helpers import report

STUDY = """\
name = "idle"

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
    return run_study("idle", STUDY)


def test_final_hands_agree_with_the_scorer(db):
    from callosum.framework.reports.idle_arm import final_hands

    key = results.runs("idle", db=db).run.iloc[0]
    f = final_hands(key, "idle", 60, db)
    one, outcome = f["one"], f["outcome"]
    assert one.sum() > 20  # a third of the trials each: left only, right only, both
    holds = f["on_target"] & ~f["idle_off"]  # the loose rule at the final posture
    # a reached trial ends where the rule first holds; a trial that ran out or stopped never met it
    assert holds[outcome == "reached"].all()
    assert not holds[np.isin(outcome, ["stopped", "oscillating"])].any()
    assert np.isin(outcome[one], ["stopped", "oscillating"]).any()  # the check above is not vacuous


def test_report_prints_teacher_and_network_lines(db):
    text = report("idle-arm", "--db", db, "--study", "idle", "--label", "visual", "--n", "30")
    assert "one-target trajectories; the strict reading keeps" in text
    assert "of one-target trials; of them, moving hand on target" in text

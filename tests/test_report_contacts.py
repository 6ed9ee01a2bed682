"""callosum report contacts on test_report_idle_arm.py's tiny visual-target study: each colliding
trial's first contact lies inside its rollout, the figures are in range, and the report
prints its lines."""

from __future__ import annotations

import numpy as np

from callosum.framework.reports import contacts
from callosum.framework.store import results
from helpers import report, two_arm
from test_report_idle_arm import db  # noqa: F401  (the same tiny visual-target study, "idle")


def test_first_contacts_lie_inside_the_colliding_rollouts(db):
    key = results.runs("idle", db=db).run.iloc[0]
    c = contacts.first_contacts(key, "idle", 80, db)
    n_colliding = len(c["pair"])
    assert n_colliding > 0  # an untrained net collides: the checks below are not vacuous
    assert ((c["along"] > 0) & (c["along"] <= 1)).all()  # never the start itself: tasks start clear
    assert (c["deviation"] >= 0).all() and np.isin(c["pair"], np.arange(6)).all()
    assert (c["teacher_clearance"] > 0).all()  # nf1's paths never touch
    assert np.isin(c["targets"], [1, 2]).all() and len(c["teacher_clearance_all"]) == 80
    lines = contacts.summary(c, 80)
    assert lines[0].startswith(f"{n_colliding:,} colliding trials of 80")


def test_the_touching_pair_is_the_bodys_closest_checked_pair():
    """The pair distances the report reads from the body's points are the two-arm
    kernel's, pair for pair, in its order (the order of PAIR_NAMES)."""
    from callosum.plugins.two_arm_planar import kernels as K

    body = two_arm()
    assert (contacts.checked_pairs(body) == K.PAIRS).all() and len(contacts.PAIR_NAMES) == len(K.PAIRS)
    pts, d = np.empty((6, 2)), np.empty(len(K.PAIRS))
    for q in np.random.default_rng(0).uniform(0, 180, (500, body.n_joints)):
        K.pair_distances(*q, body.length, K.PAIRS, pts, d)
        np.testing.assert_allclose(contacts.pair_distances(body, q), d, atol=1e-12)


def test_report_prints_its_lines(db):
    text = report("contacts", "--db", db, "--study", "idle", "--label", "visual", "--n", "30")
    assert "tune tasks (seed 7)" in text
    assert "colliding trial" in text

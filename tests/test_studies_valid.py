"""Every study file in studies/ reads and validates as `callosum validate` would: a
recipe study edited by hand (a typo in a field, a recurrent-only option on a
feedforward run) fails here, long before anyone spends hours running it."""

from __future__ import annotations

from pathlib import Path

import pytest

from callosum.framework.study import load_study

STUDY_DIR = Path(__file__).resolve().parent.parent / "studies"
STUDIES = sorted(STUDY_DIR.rglob("*.toml"))


def test_there_are_study_files():
    assert len(STUDIES) >= 10


# Studies of bodies a separate package provides (not installed with callosum): validated
# by that package's tests, and here only where it is installed.
PACKAGE_STUDIES = {"motornet_arm26": "callosum_motornet", "motornet_bimanual": "callosum_motornet"}


@pytest.mark.parametrize("path", STUDIES, ids=lambda p: p.stem)
def test_study_file_validates(path: Path):
    if path.stem in PACKAGE_STUDIES:
        pytest.importorskip(PACKAGE_STUDIES[path.stem], reason="its bodies' package is not installed")
    study = load_study(path)
    assert study.runs and len({r.key for r in study.runs}) == len(study.runs)
    assert all(r.label for r in study.runs)


def test_table2_continuous_rows_share_the_budget_in_weight_updates():
    """Table 2's continuous and reset rows compare at the same budget (issue 9, item 6):
    the same teacher set and epochs, and — since `sequence.batch` counts chains — no
    more Adam steps for the chain net than for the reset net (at least as many movements
    per minibatch), so "no difference" cannot come from a larger budget."""
    runs = {r.label: r for r in load_study(STUDY_DIR / "tables" / "table2.toml").runs}
    chains = runs["posture-to-posture, continuous training (chains of 5)"].training
    resets = runs["posture-to-posture, reset training (chains of 5)"].training
    assert chains is not None and resets is not None and chains.sequence.chain == 5
    assert (chains.trajectories, chains.epochs) == (resets.trajectories, resets.epochs)
    assert chains.sequence.batch * chains.sequence.chain >= resets.sequence.batch * (resets.sequence.chain or 1)

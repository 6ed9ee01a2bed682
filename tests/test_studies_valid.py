"""Every study file in studies/ reads and validates as `callosum validate` would: a
recipe study edited by hand (a typo in a field, a recurrent-only option on a
feedforward run) fails here, long before anyone spends hours running it."""

from __future__ import annotations

from pathlib import Path

import pytest

from callosum.framework.study import load_study

STUDIES = sorted((Path(__file__).resolve().parent.parent / "studies").glob("*.toml"))


def test_there_are_study_files():
    assert len(STUDIES) >= 10


@pytest.mark.parametrize("path", STUDIES, ids=lambda p: p.stem)
def test_study_file_validates(path: Path):
    study = load_study(path)
    assert study.runs and len({r.key for r in study.runs}) == len(study.runs)
    assert all(r.label for r in study.runs)

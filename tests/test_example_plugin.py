"""The example plugin distribution, end to end: pip installs it, ``callosum plugins``
lists it, its own contract test passes, and a study trains and scores it.

It is installed with ``pip install --target`` into a folder that only this module's
subprocesses see (``PYTHONPATH``), not into the shared environment: other test processes
that list the components meanwhile (``test_plugins`` requires only built-ins) never
see it, and removing the folder uninstalls it.
"""

from __future__ import annotations

import os
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from callosum.framework.store import results
from helpers import pip_target_install, run_ok

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "callosum-example-nets"
CALLOSUM = str(Path(sys.executable).with_name("callosum"))
STUDY = """\
name = "example-nets"
seed = 0

[[runs]]
label = "one-hidden mlp"
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
architecture = { name = "one-hidden-mlp", hidden = 8 }
training = { trajectories = 30, epochs = 2, patience = 2, goal_samples = 1 }
evaluation = { n = 20, record = 1 }
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[dict[str, str], Path]]:
    """(environment that sees the installed example, a copy of its source tree)."""
    env, source, site = pip_target_install(EXAMPLE, tmp_path_factory.mktemp("example-nets"))
    yield env, source
    shutil.rmtree(site)


def test_plugins_lists_the_installed_architecture(installed):
    env, source = installed
    listing = run_ok([CALLOSUM, "plugins"], env, source.parent).stdout
    line = next((row for row in listing.splitlines() if "one-hidden-mlp" in row), "")
    assert "architecture" in line and "example_nets" in line, listing
    assert "one-hidden-mlp" not in run_ok([CALLOSUM, "plugins"], dict(os.environ), source.parent).stdout


def test_its_own_contract_test_passes(installed):
    env, source = installed
    run_ok([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(source / "tests")], env, source)


def test_a_study_trains_and_scores_it(installed, tmp_path):
    env, _ = installed
    (tmp_path / "example.toml").write_text(STUDY)
    db = f"sqlite:///{tmp_path / 'results.db'}"
    run_ok([CALLOSUM, "run", "example.toml", "--db", db, "--artifacts", str(tmp_path / "runs")], env, tmp_path)
    (status,) = results.runs("example-nets", db=db)["status"]
    assert status == "finished"
    tidy = results.metrics("example-nets", db=db)
    values = dict(zip(tidy["name"], tidy["value"]))
    assert list(tidy[tidy.name == "val_loss"]["step"]) == [0, 1]  # two epochs of training
    assert 0.0 <= values["reached"] <= 1.0 and values["reached"] + values["colliding"] <= 1.0
    assert tidy["architecture.name"].eq("one-hidden-mlp").all()

"""Provenance: runs and caches are keyed by the code that computes them, so editing a
plugin's source trains anew instead of loading (and scoring) the old code's weights;
each run records the code ids, package versions, commit, Python and platform."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from callosum.framework import provenance
from callosum.framework.store import results
from callosum.framework.store.inspection import describe_run, run_record

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "callosum-example-nets"
PLUGIN = EXAMPLE / "src" / "callosum_example_nets" / "plugin.py"
CALLOSUM = str(Path(sys.executable).with_name("callosum"))
STUDY = """\
name = "prov"
seed = 0

[[runs]]
label = "mlp"
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
architecture = { name = "one-hidden-mlp", hidden = 6 }
training = { trajectories = 30, epochs = 2, patience = 2, goal_samples = 1 }
evaluation = { n = 20, record = 0 }
"""


def _plugin_site(root: Path) -> Path:
    """An installed-looking distribution ``prov-nets 0.1`` (a dist-info with the entry
    point, no pip needed) whose architecture is the example plugin's MLP."""
    site = root / "site"
    (site / "prov_nets").mkdir(parents=True)
    (site / "prov_nets" / "__init__.py").write_text('"""The provenance test\'s plugin."""\n')
    (site / "prov_nets" / "plugin.py").write_text(PLUGIN.read_text())
    info = site / "prov_nets-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: prov-nets\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[callosum]\nprov_nets = prov_nets.plugin\n")
    (info / "top_level.txt").write_text("prov_nets\n")
    return site


def _run(tmp_path: Path, site: Path) -> str:
    env = os.environ | {"PYTHONPATH": str(site), "CALLOSUM_CACHE": str(tmp_path / "cache")}
    out = subprocess.run([CALLOSUM, "run", "prov.toml"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def test_code_id_follows_the_source_of_the_plugin_package(tmp_path, monkeypatch):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "__init__.py").write_text("")
    (tmp_path / "pkg" / "main.py").write_text("from pkg.helper import f\nimport json\n")
    (tmp_path / "pkg" / "helper.py").write_text("def f():\n    return 1\n")
    (tmp_path / "pkg" / "unrelated.py").write_text("x = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    provenance.code_id.cache_clear()
    first = provenance.code_id("pkg.main")
    assert first.startswith("unknown 0 src:")  # no distribution declares it
    (tmp_path / "pkg" / "unrelated.py").write_text("x = 2\n")  # not imported by pkg.main
    provenance.code_id.cache_clear()
    assert provenance.code_id("pkg.main") == first
    (tmp_path / "pkg" / "helper.py").write_text("def f():\n    return 2\n")  # imported: part of its code
    provenance.code_id.cache_clear()
    assert provenance.code_id("pkg.main") != first
    provenance.code_id.cache_clear()


def test_editing_a_plugin_retrains_and_each_run_records_its_provenance(tmp_path):
    site = _plugin_site(tmp_path)
    (tmp_path / "prov.toml").write_text(STUDY)
    assert "1 finished" in _run(tmp_path, site)
    assert "0 finished, 0 failed, 1 already done" in _run(tmp_path, site)  # same code: done
    db = "sqlite:///" + str(tmp_path / "results.db")
    (old,) = results.runs("prov", db=db)["run"]
    rec = run_record(old, db=db)
    assert rec.provenance["code"]["architecture"].startswith("prov-nets 0.1 src:")
    assert rec.provenance["code"]["planner"].startswith("callosum ")
    assert {"callosum", "torch", "numpy", "numba", "prov-nets"} <= set(rec.provenance["packages"])
    assert rec.provenance["python"] == sys.version.split()[0] and rec.provenance["platform"]
    assert any(line.startswith("  code.architecture = prov-nets 0.1") for line in describe_run(rec))

    # the sigmoid → tanh edit of the issue: a new run, trained anew (not the cached weights)
    source = site / "prov_nets" / "plugin.py"
    source.write_text(source.read_text().replace("torch.sigmoid(", "torch.tanh("))
    assert "1 finished" in _run(tmp_path, site)
    (new,) = set(results.runs("prov", db=db)["run"]) - {old}
    curves = results.curves("prov", db=db, retired=True)
    val = {run: tuple(c.sort_values("epoch")["val_loss"]) for run, c in curves.groupby("run")}
    assert val[new] != val[old]  # trained with tanh units, not loaded from the sigmoid cache
    networks = [json.loads(p.read_text())["meta"] for p in (tmp_path / "cache").glob("network-*.json")]
    assert len(networks) == 2 and networks[0]["run"] == networks[1]["run"]  # one config, two codes
    assert networks[0]["code"]["architecture"] != networks[1]["code"]["architecture"]


@pytest.mark.parametrize("dirty", [False, True])
def test_git_commit_is_recorded_for_a_checkout(tmp_path, monkeypatch, dirty):
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "f").write_text("a")
    git = ["git", "-C", str(tmp_path), "-c", "user.email=t@t", "-c", "user.name=t"]
    subprocess.run([*git, "add", "f"], check=True)
    subprocess.run([*git, "commit", "-qm", "c"], check=True)
    if dirty:
        (tmp_path / "f").write_text("b")
    monkeypatch.setattr(provenance, "__file__", str(tmp_path / "provenance.py"))
    provenance.git_commit.cache_clear()
    commit = provenance.git_commit()
    provenance.git_commit.cache_clear()
    head = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert commit == head + ("+dirty" if dirty else "")

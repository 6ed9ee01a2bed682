"""Smoke runs of the issue-14 studies visual_to_touch, bilateral_search and cspace: each
real study file shrunk to tiny sizes (60 trajectories, one epoch, 30 tasks, seed 0,
small probe batteries, coarse maps) through the real pipeline and ``callosum report``."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.store import results
from helpers import report as report_command

pytestmark = pytest.mark.slow  # a smoke reproduction (deselect with -m 'not slow')

DB = "sqlite:///results.db"
ROOT = Path(__file__).resolve().parent.parent


def shrunk(name: str, keep: tuple[str, ...] | None = None, path: str | None = None) -> str:
    """studies/``path``.toml (by default beyond/``name``; its study ``name``) at tiny sizes, renamed ``name-smoke``."""
    text = (ROOT / "studies" / f"{path or 'beyond/' + name}.toml").read_text()
    text = re.sub(r"trajectories = \d+", "trajectories = 60", text)
    text = re.sub(r"epochs = \d+", "epochs = 1", text)
    text = re.sub(r"n = \d+, record = \d+", "n = 30, record = 0", text)
    text = re.sub(r"sequence = \{ batch = \d+", "sequence = { batch = 16, settle = 3", text)
    text = re.sub(r"problems = \d+", "problems = 40", text)  # relabelling rounds
    text = re.sub(r"(seed\"?) = \[[0-9, ]+\]", r"\1 = [0]", text)
    text = re.sub(r"resolution = (\d+)", lambda m: f"resolution = {int(m.group(1)) // 4}", text)
    text = text.replace(
        '{ name = "receptive-field" }',
        '{ name = "receptive-field", postures = 1, arc = 8, grid = 2, shuffles = 20, figures = false }',
    )
    text = text.replace('{ name = "bimanual" }', '{ name = "bimanual", grid = 2, directions = 2, shuffles = 20 }')
    if keep is not None:
        head, *runs = text.split("[[runs]]")
        runs = [r for r in runs if re.search(r'label = "([^"]*)"', r).group(1) in keep]
        text = "[[runs]]".join([head, *runs])
    return text.replace(f'name = "{name}"', f'name = "{name}-smoke"', 1)


def run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, keep: tuple[str, ...] | None = None):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "study.toml").write_text(shrunk(name, keep))
    out = CliRunner().invoke(app, ["run", "study.toml"])
    assert out.exit_code == 0, out.output
    runs = results.runs(f"{name}-smoke", db=DB)
    assert set(runs.status) == {"finished"}, runs[["label", "status", "error"]]
    return runs


def report(name: str) -> str:
    """``callosum report`` of study ``name`` (its report's name: hyphens) on its smoke run."""
    return report_command(name.replace("_", "-"), "--study", f"{name}-smoke", "--db", DB)


def test_visual_to_touch_smoke(tmp_path, monkeypatch):
    runs = run(tmp_path, monkeypatch, "visual_to_touch")
    assert len(runs) == 4
    fields = results.probes("visual_to_touch-smoke", probe="receptive-field", db=DB)
    assert set(fields.label) == {"dual task (visual target)", "visual-to-touch (visual trials)"}
    assert {"mean_coherence", "bimodal_fraction"} <= set(fields.name)
    out = report("visual_to_touch")
    assert "| visual-to-touch (visual trials) |" in out and "| dual task (visual target) |" in out
    assert "| coherence r, untrained | coherence r, shuffled |" in out  # the study's probe_nulls beside each net


def test_bilateral_search_smoke(tmp_path, monkeypatch):
    labels = ("fully-segregated, detached commissure", "segregated-subcortical 16+16, k = 4", "layered (p2p)")
    text = (ROOT / "studies" / "beyond" / "bilateral_search.toml").read_text()
    assert all(f'label = "{label}"' in text for label in labels)
    run(tmp_path, monkeypatch, "bilateral_search", labels)
    counts = results.probes("bilateral_search-smoke", probe="bimanual", db=DB)
    assert set(counts.label) == set(labels)
    assert "exclusively-bilateral" in set(counts[counts.name == "count"].condition)
    out = report("bilateral_search")
    assert out.count("| layered (p2p) | 0 |") == 1 and "first configuration with any:" in out
    # the study's probe_nulls: each net's count at its initial weights and shuffled, beside it
    assert "| excl. bilateral | excl., untrained | excl., shuffled |" in out
    assert "in the same networks untrained (the null):" in out and "in the same networks shuffled (the null):" in out


def test_bilateral_search_validates_whole(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = CliRunner().invoke(app, ["validate", str(ROOT / "studies" / "beyond" / "bilateral_search.toml")])
    assert out.exit_code == 0, out.output
    assert "with 32 run(s)" in " ".join(out.output.split())


def test_cspace_smoke(tmp_path, monkeypatch):
    runs = run(tmp_path, monkeypatch, "cspace")
    assert len(runs) == 7  # 32, 48, 64 cells per joint (here 8, 12, 16) × 56 and 112 sensors; radius 1/12
    summary = results.summary("cspace-smoke", db=DB)
    same_task = ~summary.label.str.contains("radius 1/12")  # the scaled radius is a harder task
    assert (summary["reached"][same_task] > 0.5).all() and summary["reached"][~same_task].notna().all()


def test_bilateral_followup_smoke(tmp_path, monkeypatch):
    runs = run(tmp_path, monkeypatch, "bilateral_followup")
    assert len(runs) == 2
    out = report_command("bilateral-search", "--study", "bilateral_followup-smoke", "--db", DB)
    assert "first configuration with any:" in out

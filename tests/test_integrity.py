"""Integrity on read: artifacts are checked against their stored checksums when used
(evaluate, view), a run key in several studies is picked with --study, and an unreadable
training checkpoint is discarded with a warning instead of failing every retry."""

from __future__ import annotations

import sys
from datetime import datetime, timezone

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from callosum.framework import cli, cli_results

from callosum.framework.store import db
from callosum.framework.learn.networks import save_weights
from callosum.framework.learn.trained import build_network
from callosum.framework.study import parse_study
from callosum.framework.learn.checkpoints import CheckpointWarning, load_checkpoint
from test_networks import _train, small_set  # noqa: F401  (small_set is a fixture)

NOW = datetime(2024, 1, 1, tzinfo=timezone.utc)
DB = "sqlite:///results.db"  # the trained fixture's database
STUDY = """\
name = "{name}"
[defaults]
body = {{ name = "two-arm-planar" }}
task = {{ name = "posture-to-posture" }}
evaluation = {{ n = 10, record = 1 }}
[[runs]]
label = "net"
planner = {{ name = "nf1" }}
architecture = {{ name = "feedforward" }}
training = {{ trajectories = 10, epochs = 1 }}
"""


@pytest.fixture
def trained(tmp_path, monkeypatch, db_url):
    """One (untrained) network run recorded in two studies, with weights and a recording,
    in a database on each backend (``invoke`` passes it as --db)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys.modules[__name__], "DB", db_url)
    engine = db.connect(db_url)
    for name in ("first", "second"):
        study = parse_study(STUDY.format(name=name), f"{name}.toml")
        (spec,) = study.runs
        folder = tmp_path / "runs" / name
        body, task = spec.component("body"), spec.component("task")
        weights = save_weights(folder / "weights.pt", build_network(spec, body, task), {"run": spec.key})
        (folder / "rollouts.rrd").write_bytes(b"a recording")
        result = db.RunResult([("reached", 0, 0.0)], [("weights", weights), ("rollouts", folder / "rollouts.rrd")])
        db.record_run(engine, study, spec, result=result, error=None, started_at=NOW, finished_at=NOW)
    engine.dispose()
    np.savez(tmp_path / "p.npz", start=[[89.0, 87.0, 126.0, 99.0]], goal=[[72.0, 63.0, 155.0, 101.0]])
    return spec.key


def invoke(*args: str):
    return CliRunner().invoke(cli.app, [*args, "--db", DB])


def test_a_run_in_several_studies_is_picked_with_study(trained, tmp_path, monkeypatch) -> None:
    ambiguous = invoke("evaluate", trained[:8], "--problems", "p.npz", "--out", "e.npz")
    assert ambiguous.exit_code == 2 and "several studies (first, second): choose one with --study" in ambiguous.output
    ok = invoke("evaluate", trained[:8], "--problems", "p.npz", "--out", "e.npz", "--study", "second")
    assert ok.exit_code == 0, ok.output
    opened = []
    monkeypatch.setattr(cli_results.subprocess, "call", lambda argv, **_: opened.append(argv[-1]) or 0)
    assert invoke("view", trained[:8], "--native").exit_code == 2
    assert invoke("view", trained[:8], "--study", "first", "--native").exit_code == 0
    assert opened == [str(tmp_path / "runs" / "first" / "rollouts.rrd")]


def test_a_changed_artifact_is_refused(trained, tmp_path, monkeypatch) -> None:
    weights = tmp_path / "runs" / "first" / "weights.pt"
    blob = bytearray(weights.read_bytes())
    blob[len(blob) // 2] ^= 0x01  # one flipped bit: torch would still load it
    weights.write_bytes(bytes(blob))
    bad = invoke("evaluate", trained, "--problems", "p.npz", "--out", "e.npz", "--study", "first")
    assert bad.exit_code == 2 and f"{weights}: checksum mismatch" in bad.output, bad.output
    assert not (tmp_path / "e.npz").exists()
    (tmp_path / "runs" / "second" / "rollouts.rrd").write_bytes(b"another recording")
    monkeypatch.setattr(cli_results.subprocess, "call", lambda argv: pytest.fail("opened a changed recording"))
    view = invoke("view", trained, "--study", "second")
    assert view.exit_code == 2 and "rollouts.rrd: checksum mismatch" in view.output
    (tmp_path / "runs" / "second" / "rollouts.rrd").unlink()
    gone = invoke("view", trained, "--study", "second")
    assert gone.exit_code == 2 and "the rollouts artifact of run" in gone.output and "is missing" in gone.output


def test_an_unreadable_checkpoint_is_discarded_and_training_starts_over(small_set, tmp_path) -> None:
    checkpoint = tmp_path / "c.pt"
    clean, _ = _train(small_set, 2, tmp_path / "clean.pt")
    checkpoint.write_bytes(b"PK\x03\x04 half a zip archive")
    with pytest.warns(CheckpointWarning, match=f"checkpoint {checkpoint} is unreadable"):
        net, _ = _train(small_set, 2, checkpoint)
    for a, b in zip(clean.state_dict().values(), net.state_dict().values()):
        torch.testing.assert_close(a, b)  # a fresh start, to the same weights
    assert not checkpoint.exists() and load_checkpoint(checkpoint) is None

"""Issue 33, items 1 and 4: a bit-flipped training checkpoint is caught by its checksum
and training goes on from the last good one (to a clean run's weights); a finished run
whose artifact is corrupt or deleted is rebuilt by ``callosum run --rebuild RUN``, from
the trained-network cache or from scratch, bit-identically, and replaces the recorded
result only when it agrees with it; ``callosum cache ls`` says which entry is corrupt."""

from __future__ import annotations

import contextlib
import io
from datetime import datetime, timezone
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from callosum.framework import worker
from callosum.framework.cli import app
from callosum.framework.learn import loop
from callosum.framework.learn.checkpoints import CheckpointWarning
from callosum.framework.store import cache, db, results
from callosum.framework.study import parse_study
from callosum.framework.study.names import study_folder
from test_networks import _train, small_set  # noqa: F401  (small_set is a fixture)

STUDY = """\
name = "rebuild"
seed = 3
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
evaluation = { n = 8, record = 0, strict = false }
[[runs]]
label = "net"
architecture = { name = "feedforward", hidden = [6, 5] }
training = { trajectories = 60, epochs = 2, batch_size = 256 }
[[runs]]
label = "planner"
"""
NOW = datetime(2024, 1, 1, tzinfo=timezone.utc)
TIMINGS = {"train_seconds", "samples_per_s", "evaluation_seconds", "rollouts_per_s", "plan_ms_per_task"}


def flip_a_weight(checkpoint: Path) -> None:
    """Flip bit 30 of one stored weight (0.065 → 2.2e37, as in the issue), wherever the
    checkpoint keeps its tensors."""
    blob = bytearray(checkpoint.read_bytes())
    head = bytes(blob).partition(b"\n")[2] if blob.startswith(b"callosum-checkpoint") else bytes(blob)
    state = torch.load(io.BytesIO(head), map_location="cpu", weights_only=True)["model"]
    weight = max(state.values(), key=lambda t: t.numel())
    at = bytes(blob).find(weight.contiguous().numpy().tobytes()[:16])
    assert at > 0 and abs(float(weight.view(-1)[0])) < 2
    blob[at + 3] ^= 0x40
    checkpoint.write_bytes(bytes(blob))


def interrupted_after(epochs: int, small_set, checkpoint: Path, monkeypatch) -> None:  # noqa: F811
    """Train toward 3 epochs and stop (Ctrl-C) right after epoch ``epochs``'s checkpoint."""
    seen = []

    class Dies:
        def __call__(self, k):
            seen.append(k)
            if k and len([s for s in seen if s]) == epochs:
                raise KeyboardInterrupt

        def note(self, text):
            pass

    with monkeypatch.context() as m:
        m.setattr(loop, "progress_bar", lambda *a: contextlib.nullcontext(Dies()))
        with pytest.raises(KeyboardInterrupt):
            _train(small_set, 3, checkpoint)


def test_a_bit_flipped_checkpoint_is_refused_and_training_goes_on_from_the_last_good_one(
    small_set,  # noqa: F811
    tmp_path,
    monkeypatch,
    capsys,
) -> None:
    clean, _ = _train(small_set, 3, tmp_path / "clean.pt")
    checkpoint = tmp_path / "c.pt"
    interrupted_after(2, small_set, checkpoint, monkeypatch)
    prev = checkpoint.with_name("c.pt.prev")  # epoch 1's, beside epoch 2's
    flip_a_weight(checkpoint)
    with pytest.warns(CheckpointWarning, match=rf"checkpoint {checkpoint} is unreadable \(checksum mismatch") as caught:
        net, result = _train(small_set, 3, checkpoint)
    assert f"training resumes from {prev}" in str(caught[0].message)
    assert f"resuming training at epoch 1 from {prev}" in capsys.readouterr().err
    assert [e for name, e, _ in result.metrics if name == "val_loss"] == [0, 1, 2]
    for a, b in zip(clean.state_dict().values(), net.state_dict().values()):
        assert torch.equal(a, b)  # bit for bit a clean run's weights
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("c.pt")) == ["c.pt.corrupt"]


def test_with_every_checkpoint_bad_training_starts_over_to_the_same_weights(small_set, tmp_path, monkeypatch) -> None:  # noqa: F811
    clean, _ = _train(small_set, 3, tmp_path / "clean.pt")
    checkpoint = tmp_path / "c.pt"
    interrupted_after(2, small_set, checkpoint, monkeypatch)
    flip_a_weight(checkpoint)
    prev = checkpoint.with_name("c.pt.prev")
    prev.write_bytes(prev.read_bytes()[:-100])  # truncated
    with pytest.warns(CheckpointWarning, match="training starts over"):
        net, _ = _train(small_set, 3, checkpoint)
    for a, b in zip(clean.state_dict().values(), net.state_dict().values()):
        assert torch.equal(a, b)


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


@pytest.fixture
def studied(tmp_path, monkeypatch):
    """The study run once in ``tmp_path`` with a cache of its own; returns its net run's key."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("CALLOSUM_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv(cache.REFRESH_ENV, raising=False)
    (tmp_path / "s.toml").write_text(STUDY)
    done = invoke("run", "s.toml", "--db", "sqlite:///r.db")
    assert done.exit_code == 0, done.output
    frame = results.runs("rebuild", db="sqlite:///r.db")
    return frame[frame.label == "net"]["run"].item()


def repeatable(url: str = "sqlite:///r.db"):
    frame = results.metrics("rebuild", db=url)
    frame = frame[~frame.name.isin(TIMINGS)]
    return frame[["run", "name", "step", "value"]].sort_values(["run", "name", "step"]).reset_index(drop=True)


def test_run_rebuild_recomputes_a_corrupt_or_deleted_artifact_bit_identically(studied, tmp_path) -> None:
    key, url = studied, "sqlite:///r.db"
    weights = results.artifact(key, "weights", db=url)
    sha, metrics = db.file_sha256(weights), repeatable()
    timings = results.metrics("rebuild", db=url).set_index(["run", "name", "step"])["value"]
    blob = bytearray(weights.read_bytes())
    blob[len(blob) // 2] ^= 0x01
    weights.write_bytes(bytes(blob))
    told = invoke("evaluate", key[:8], "--db", url, "--problems", "p.npz", "--out", "e.npz")
    assert told.exit_code == 2 and f"rebuild it with: callosum run s.toml --rebuild {key[:12]}" in told.output
    again = invoke("run", "s.toml", "--db", url)
    assert again.exit_code == 0 and "2 already done" in again.output and db.file_sha256(weights) != sha

    rebuilt = invoke("run", "s.toml", "--db", url, "--rebuild", key[:8])
    assert rebuilt.exit_code == 0, rebuilt.output
    assert "1 finished (1 rebuilt)" in rebuilt.output and "1 already done" in rebuilt.output
    assert results.artifact(key, "weights", db=url) == weights and db.file_sha256(weights) == sha
    assert repeatable().equals(metrics)
    now = results.metrics("rebuild", db=url).set_index(["run", "name", "step"])["value"]
    assert now[(key, "train_seconds", 0)] == timings[(key, "train_seconds", 0)]  # the cached training

    # deleted, and its network's cache entry corrupt: trained again from scratch, to the same bits
    weights.unlink()
    (entry,) = [e for e in cache.entries(tmp_path / "cache") if e.kind == "network"]
    params = max((f for f in entry.files if f.suffix == ".npy"), key=lambda f: f.stat().st_size)
    params.write_bytes(params.read_bytes()[:-8])
    with pytest.warns(cache.CacheWarning, match="unusable"):
        scratch = invoke("run", "s.toml", "--db", url, "--rebuild", key)
    assert scratch.exit_code == 0, scratch.output
    assert db.file_sha256(weights) == sha and repeatable().equals(metrics)


def test_a_rebuild_that_differs_or_fails_keeps_the_recorded_result(studied, monkeypatch) -> None:
    key, url = studied, "sqlite:///r.db"
    before, sha = repeatable(), db.file_sha256(results.artifact(key, "weights", db=url))
    real = worker.train_and_evaluate

    def another_result(ctx):
        out = real(ctx)
        out.metrics = [m._replace(value=m.value + 1) if m.name == "reached" else m for m in out.metrics]
        return out

    monkeypatch.setattr(worker, "train_and_evaluate", another_result)
    differs = invoke("run", "s.toml", "--db", url, "--rebuild", key[:10])
    assert differs.exit_code == 1 and "not rebuilt" in differs.output
    assert "the rebuild differs from the recorded result (metric 'reached'" in differs.output
    monkeypatch.setattr(worker, "train_and_evaluate", lambda ctx: 1 / 0)
    fails = invoke("run", "s.toml", "--db", url, "--rebuild", key[:10])
    assert fails.exit_code == 1 and "the rebuild failed (ZeroDivisionError" in fails.output
    assert repeatable().equals(before) and set(results.runs("rebuild", db=url).status) == {"finished"}
    assert db.file_sha256(results.artifact(key, "weights", db=url)) == sha
    assert not list(
        (Path("runs") / study_folder("rebuild")).glob("*/attempt-*")
    )  # and no claim left: a plain run skips both
    assert "2 already done" in invoke("run", "s.toml", "--db", url).output


def test_rebuild_names_runs_of_the_study_only(studied) -> None:
    for prefix in ("zzzz", ""):
        out = invoke("run", "s.toml", "--db", "sqlite:///r.db", "--rebuild", prefix)
        assert out.exit_code == 2 and "Traceback" not in out.output, out.output
        assert f"s.toml: --rebuild {prefix!r}: 0 runs of study 'rebuild' match" in out.output


def test_a_claimed_rebuild_keeps_the_finished_row_until_the_new_one_commits(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'c.db'}"
    engine = db.connect(url)
    study = parse_study(STUDY, "s.toml")
    spec = study.runs[1]
    db.register_study(engine, study)
    first = db.RunResult([("reached", 0, 1.0)], [])
    db.record_run(engine, study, spec, result=first, error=None, started_at=NOW, finished_at=NOW)
    owner = db.driver_id()
    assert db.claim_run(engine, study, spec, owner, stale_after_s=60) is None  # finished: not without rebuild
    assert db.claim_run(engine, study, spec, owner, stale_after_s=60, rebuild=True) is not None
    assert db.finished_keys(engine, "rebuild") == {spec.key}  # readers still see the recorded run
    with pytest.raises(ValueError, match="already finished"):  # a failure never replaces it
        db.record_run(engine, study, spec, result=None, error="boom", started_at=NOW, finished_at=NOW, replace=True)
    second = db.RunResult([("reached", 0, 1.0), ("extra", 0, 2.0)], [])
    db.record_run(
        engine, study, spec, result=second, error=None, started_at=NOW, finished_at=NOW, owner=owner, replace=True
    )
    assert db.finished_metrics(engine, "rebuild", spec.key) == [("reached", 0, 1.0), ("extra", 0, 2.0)]
    engine.dispose()


def test_cache_ls_reports_a_truncated_entry_as_corrupt(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("CALLOSUM_CACHE", str(tmp_path))
    monkeypatch.delenv(cache.REFRESH_ENV, raising=False)
    cache.cached_array("cmap", {"v": 1}, lambda: torch.arange(1000.0).numpy())
    cache.cached_array("teacher", {"v": 2}, lambda: torch.arange(1000.0).numpy())
    (array,) = tmp_path.glob("cmap-*.npy")
    array.write_bytes(array.read_bytes()[:-200])
    out = invoke("cache", "ls")
    assert out.exit_code == 0, out.output
    cells = [[c.strip() for c in line.split("│")[1:-1]] for line in out.output.splitlines() if "KiB │" in line]
    states = {row[1]: row[-1] for row in cells}
    assert states == {"cmap": "corrupt", "teacher": "ok"}, out.output
    assert f"{array}: checksum mismatch" in out.output

"""Bad input is refused up front, in one line naming the file (and array or field), with
exit status 2 (1 for a database server that does not answer), no traceback, and nothing
written: problems files, database URLs and files, and unwritable outputs."""

from __future__ import annotations

import os
import sqlite3
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app
from helpers import outcome_lines
from test_cli import STUDY

PLAN = ["plan", "--task", "posture-to-posture", "--planner", "straight-line"]
GOOD = {"start": [[89.0, 87.0, 126.0, 99.0]], "goal": [[72.0, 63.0, 155.0, 101.0]]}


@pytest.fixture
def env(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(STUDY)
    return tmp_path


def refused(args: list[str], *needles: str, code: int = 2) -> str:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output and result.exception is None or isinstance(result.exception, SystemExit)
    lines = outcome_lines(result.output)  # a progress line or two (`run` says what it loads), then the one
    assert len(lines) == 1, result.output
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def _problems(path: Path, **arrays) -> Path:
    np.savez(path, **{k: np.asarray(v) for k, v in {**GOOD, **arrays}.items()})
    return path


def test_a_good_problems_file_plans(env) -> None:
    result = CliRunner().invoke(app, [*PLAN, "--problems", str(_problems(env / "p.npz")), "--out", "o.npz"])
    assert result.exit_code == 0, result.output


@pytest.mark.parametrize(
    "arrays, needles",
    [
        ({"goal": [[100.0, 80.0, 100.0, 80.0]]}, ["p.npz: 'goal' row 0: (100, 80, 100, 80) is a colliding posture"]),
        (
            {"start": [[500.0, 87.0, 126.0, 99.0]]},
            ["p.npz: 'start' row 0: (500, 87, 126, 99) lies outside the joint limits"],
        ),
        ({"start": np.zeros((0, 4)), "goal": np.zeros((0, 4))}, ["p.npz: no problems"]),
        ({"start": [["a", "b", "c", "d"]]}, ["p.npz: array 'start' holds <U1 values"]),
        ({"goal": [[72.0, 63.0, 155.0]]}, ["p.npz: array 'goal' must have shape"]),
    ],
)
def test_bad_problems_files_are_refused(env, arrays, needles) -> None:
    path = _problems(env / "p.npz", **arrays)
    refused([*PLAN, "--problems", str(path), "--out", "o.npz"], *needles)
    assert not (env / "o.npz").exists()


@pytest.mark.parametrize(
    "write",
    [
        lambda p: np.save(open(p, "wb"), np.zeros((3, 4))),  # an .npy under an .npz name
        lambda p: p.write_bytes(os.urandom(300)),
        lambda p: p.write_text("start,goal\n1,2\n"),
    ],
)
def test_files_that_are_not_npz_archives_are_refused(env, write) -> None:
    path = env / "p.npz"
    write(path)
    line = refused([*PLAN, "--problems", str(path), "--out", "o.npz"], str(path))
    assert "not an .npz archive" in line or "cannot read problems file" in line


def test_plan_out_unwritable_fails_before_planning(env) -> None:
    (env / "file.txt").write_text("")
    refused([*PLAN, "--n", "5", "--out", "file.txt/o.npz"], "--out file.txt/o.npz", "not a directory")
    (env / "dir.npz").mkdir()
    refused([*PLAN, "--n", "5", "--out", "dir.npz"], "dir.npz: is a directory")


@pytest.mark.parametrize(
    "url, needles",
    [
        ("notaurl", ["malformed database URL 'notaurl'"]),
        ("foo://x/y", ["unknown database dialect 'foo'"]),
        ("mysql://u@localhost/d", ["database driver 'MySQLdb'", "not installed"]),
        ("sqlite:///nowhere/results.db", ["nowhere/results.db: no such directory nowhere"]),
        ("sqlite:///.", ["is a directory"]),
    ],
)
def test_unusable_database_urls_are_refused_by_every_command(env, url, needles) -> None:
    for args in (["run", "tiny.toml"], ["results"], ["results", "tiny"], ["view", "abc"]):
        refused([*args, "--db", url], f"--db {url}", *needles)
    assert sorted(os.listdir(env)) == ["tiny.toml"]  # nothing written


@pytest.mark.parametrize("content", [os.urandom(4096), b"just some text\n" * 50])
def test_a_file_that_is_no_database_is_refused(env, content) -> None:
    (env / "r.db").write_bytes(content)
    for args in (["run", "tiny.toml"], ["results"]):
        refused([*args, "--db", "sqlite:///r.db"], "r.db is not a SQLite database")
    assert (env / "r.db").read_bytes() == content and not (env / "runs").exists()


def test_a_server_that_does_not_answer_exits_1(env) -> None:
    url = "postgresql+psycopg://nobody@127.0.0.1:9/nothing"  # the discard port: nothing listens
    pytest.importorskip("psycopg")
    for args in (["run", "tiny.toml"], ["results"]):
        refused([*args, "--db", url], "cannot reach the database at postgresql+psycopg://nobody@127.0.0.1:9", code=1)


def test_a_failing_database_line_never_shows_its_password(env) -> None:
    url = "postgresql+psycopg://nobody:s3cret@127.0.0.1:9/nothing"  # nothing listens on the discard port
    pytest.importorskip("psycopg")
    for args in (["run", "tiny.toml"], ["results"], ["report", "bodies"]):
        line = refused([*args, "--db", url], "postgresql+psycopg://nobody:***@127.0.0.1:9", code=1)
        assert "s3cret" not in line


def test_a_read_only_database_is_read_and_not_written(env) -> None:
    assert CliRunner().invoke(app, ["run", "tiny.toml"]).exit_code == 0
    ro = f"sqlite:///file:{env / 'results.db'}?mode=ro&uri=true"
    before = (env / "results.db").read_bytes()
    listing = CliRunner().invoke(app, ["results", "--db", ro])
    assert listing.exit_code == 0 and "tiny" in listing.output, listing.output
    refused(["run", "tiny.toml", "--db", ro], "results.db is read-only")
    assert (env / "results.db").read_bytes() == before


def test_a_database_on_a_read_only_file_system(env, tmp_path) -> None:
    assert CliRunner().invoke(app, ["run", "tiny.toml"]).exit_code == 0
    mount = tmp_path / "ro"
    mount.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mount)]).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        with sqlite3.connect(env / "results.db") as src, sqlite3.connect(mount / "results.db") as dst:
            src.backup(dst)
        dst.close()
        assert subprocess.run(["mount", "-o", "remount,ro", str(mount)]).returncode == 0
        url = f"sqlite:///{mount / 'results.db'}"
        listing = CliRunner().invoke(app, ["results", "tiny", "--db", url])
        assert listing.exit_code == 0 and "straight" in listing.output, listing.output
        refused(["run", "tiny.toml", "--db", url], "results.db is read-only")
    finally:
        subprocess.run(["umount", str(mount)])


ETA = """\
name = "eta"
[[runs]]
body = {{ name = "two-arm-planar" }}
task = {{ name = "posture-to-posture" }}
planner = {{ name = "nf1", eta = 0.5 }}
architecture = {{ name = "feedforward" }}
{rollout}
"""


@pytest.mark.parametrize(
    "rollout, field", [("", "runs.0.planner.eta"), ("rollout = { eta = 2.0 }", "runs.0.rollout.eta")]
)
def test_one_step_length_for_teacher_and_rollout(env, rollout, field) -> None:
    (env / "eta.toml").write_text(ETA.format(rollout=rollout))
    line = refused(["validate", "eta.toml"], "eta.toml:", field, "differs from planner.eta = 0.5")
    assert "rollout.eta = " in line
    (env / "eta.toml").write_text(ETA.format(rollout="rollout = { eta = 0.5 }"))
    assert CliRunner().invoke(app, ["validate", "eta.toml"]).exit_code == 0

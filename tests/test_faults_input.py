"""Issue 33, items 5, 7, 8, 9 and 10: peers that accept a connection and never answer,
study names and labels, what ``callosum serve`` publishes, problems files that are
broken or whose derived goals are unusable, and remote dask schedulers.

Every server made here listens on 127.0.0.1 only, and every loop is bounded in count
and in time."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.store import engines
from callosum.framework.study.names import LABEL_MAX, NAME_MAX, run_folder, study_folder
from test_bad_input import PLAN, refused
from test_cli import STUDY
from helpers import two_arm

# --- a peer that accepts connections and never answers


class HungPeer:
    """A TCP server on 127.0.0.1 that accepts up to ``most`` connections, reads nothing
    and answers nothing (``garbage``: bytes no protocol expects), for at most ``life_s``
    seconds; then it closes them all."""

    def __init__(self, most: int = 16, life_s: float = 30.0, garbage: bool = False) -> None:
        self.server = socket.socket()
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(most)
        self.server.settimeout(0.1)
        self.port = self.server.getsockname()[1]
        self.most, self.deadline, self.held, self.garbage = most, time.monotonic() + life_s, [], garbage
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._accept, daemon=True)
        self.thread.start()

    def _accept(self) -> None:
        while not self.stop.is_set() and time.monotonic() < self.deadline and len(self.held) < self.most:
            try:
                self.held.append(self.server.accept()[0])
            except socket.timeout:
                continue
            if self.garbage:
                self.held[-1].sendall(b"\xff" * 64)
        self.stop.wait(max(0.0, self.deadline - time.monotonic()))
        for conn in self.held:
            conn.close()
        self.server.close()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)


@pytest.fixture
def hung() -> Iterator[HungPeer]:
    peer = HungPeer()
    yield peer
    peer.close()


@pytest.fixture
def env(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(STUDY)
    return tmp_path


def timed(args: list[str], *needles: str, code: int) -> float:
    """``refused(args, *needles, code)``, returning the seconds it took."""
    t0 = time.monotonic()
    refused(args, *needles, code=code)
    return time.monotonic() - t0


# --- item 5: a database server that never answers


def test_a_database_server_that_never_answers_fails_within_its_timeout(env, hung, monkeypatch) -> None:
    pytest.importorskip("psycopg")
    monkeypatch.setenv("CALLOSUM_DB_TIMEOUT", "2")
    url = f"postgresql+psycopg://nobody@127.0.0.1:{hung.port}/nothing"
    for args in (["results"], ["results", "tiny"], ["run", "tiny.toml"]):
        took = timed([*args, "--db", url], "cannot reach the database", "connection timeout expired", code=1)
        assert took < 10, f"{args}: {took:.1f} s"
    assert sorted(p.name for p in env.iterdir()) == ["tiny.toml"]  # nothing written


def test_the_url_sets_the_timeout_and_a_bad_setting_is_refused(env, hung, monkeypatch) -> None:
    pytest.importorskip("psycopg")
    url = f"postgresql+psycopg://nobody@127.0.0.1:{hung.port}/nothing?connect_timeout=2"
    assert timed(["results", "--db", url], "no answer within 2 s", code=1) < 10
    monkeypatch.setenv("CALLOSUM_DB_TIMEOUT", "soon")
    refused(["results", "--db", url.partition("?")[0]], "CALLOSUM_DB_TIMEOUT='soon'", "positive number", code=2)


def test_every_server_connection_has_its_timeouts() -> None:
    from sqlalchemy import make_url

    args = engines.server_timeouts(make_url("postgresql+psycopg://u@h/d"))
    assert args["connect_timeout"] == 30 and args["tcp_user_timeout"] == 30_000 and args["keepalives"] == 1
    assert args["options"] == "-c statement_timeout=300000"
    given = engines.server_timeouts(make_url("postgresql+psycopg2://u@h/d?connect_timeout=5&options=-c%20x%3D1"))
    assert given["tcp_user_timeout"] == 5000 and "connect_timeout" not in given and "options" not in given
    assert engines.server_timeouts(make_url("sqlite:///r.db")) == {}


# --- item 10 (and 5): dask schedulers

DASK = """\
name = "remote"
executor = {{ name = "dask", address = "{address}"{more} }}
[defaults]
body = {{ name = "two-arm-planar" }}
task = {{ name = "posture-to-posture" }}
planner = {{ name = "straight-line" }}
evaluation = {{ n = 4, record = 0, strict = false }}
"""


def test_a_remote_scheduler_is_refused_unless_trusted(env) -> None:
    pytest.importorskip("distributed")
    (env / "far.toml").write_text(DASK.format(address="tcp://10.11.12.13:8786", more=""))
    for command in ("validate", "run"):
        refused(
            [command, "far.toml"],
            "far.toml:2: executor: address 'tcp://10.11.12.13:8786' is not a loopback address",
            "exchanges pickles",
            "--trust-scheduler",
        )
    assert CliRunner().invoke(app, ["validate", "far.toml", "--trust-scheduler"]).exit_code == 0
    (env / "trusted.toml").write_text(DASK.format(address="tcp://10.11.12.13:8786", more=", trusted = true"))
    assert CliRunner().invoke(app, ["validate", "trusted.toml"]).exit_code == 0
    (env / "near.toml").write_text(DASK.format(address="tcp://127.0.0.1:8786", more=""))
    assert CliRunner().invoke(app, ["validate", "near.toml"]).exit_code == 0
    assert sorted(p.name for p in env.iterdir()) == ["far.toml", "near.toml", "tiny.toml", "trusted.toml"]


@pytest.mark.parametrize(
    "address, near",
    [
        ("tcp://127.0.0.1:8786", True),
        ("127.0.0.2:8786", True),
        ("tcp://[::1]:8786", True),
        ("tcp://localhost:8786", True),
        ("inproc://10.0.0.1/1/2", True),
        ("tcp://10.0.0.1:8786", False),
        ("tls://[2001:db8::1]:8786", False),
        ("tcp://login-node:8786", False),
        ("tcp://localhost.example.org:8786", False),
    ],
)
def test_loopback_addresses(address, near) -> None:
    pytest.importorskip("distributed")
    from callosum.plugins.executors.dask import loopback

    assert loopback(address) is near


def test_a_scheduler_that_never_answers_fails_within_its_timeout(env, hung) -> None:
    pytest.importorskip("distributed")
    (env / "hung.toml").write_text(DASK.format(address=f"tcp://127.0.0.1:{hung.port}", more=", timeout = 2"))
    took = timed(
        ["run", "hung.toml"],
        f"hung.toml: executor 'dask': the scheduler at tcp://127.0.0.1:{hung.port} did not answer within 2 s",
        code=1,
    )
    assert took < 15, f"{took:.1f} s"


def test_a_peer_that_is_no_scheduler_is_one_line() -> None:
    pytest.importorskip("distributed")
    from callosum.plugins.executors.dask import SchedulerUnreachable, _handshake

    peer = HungPeer(garbage=True)
    try:
        with pytest.raises(SchedulerUnreachable, match="did not answer as a dask scheduler does") as info:
            _handshake(f"tcp://127.0.0.1:{peer.port}", 2.0)
    finally:
        peer.close()
    assert info.value.exit_code == 1 and "\n" not in str(info.value)


# --- item 7: names and labels


LONG_LABEL = "x" * (LABEL_MAX + 1)


@pytest.mark.parametrize(
    "name, label, needle",
    [
        ("..", "a", "2: name: a study name is 1 to 100 letters"),
        (".", "a", "2: name: a study name"),
        ("a/b", "a", "2: name: a study name"),
        ("-x", "a", "2: name: a study name"),
        ("n" * 500, "a", "this one has 500 characters"),
        ("ok", LONG_LABEL, f"runs.0.label: a label has at most {LABEL_MAX} characters; this one has {LABEL_MAX + 1}"),
        ("ok", "two\\nlines", "runs.0.label: a label is one line of printable characters; this one holds '\\n'"),
    ],
)
def test_names_and_labels_are_refused_the_same_on_every_database(env, db_url, name, label, needle) -> None:
    """Before any database is touched: the rule is the study file's, not the column's."""
    text = f'\nname = "{name}"\n' + STUDY.split("\n", 1)[1].replace('label = "nf1"', f'label = "{label}"')
    (env / "s.toml").write_text(text)
    for command in (["validate", "s.toml"], ["run", "s.toml", "--db", db_url]):
        lines = CliRunner().invoke(app, command).output.strip().splitlines()
        assert any(needle in line and line.startswith("s.toml:") for line in lines), lines
        assert all(len(line) < 400 for line in lines)  # a long value is shown cut short
    assert sorted(p.name for p in env.iterdir()) == ["s.toml", "tiny.toml"]  # no runs/ folder, no database


def test_the_longest_name_and_label_are_accepted(env) -> None:
    text = STUDY.replace('name = "tiny"', f'name = "{"n" * NAME_MAX}"').replace(
        'label = "nf1"', f'label = "{"l" * LABEL_MAX}"'
    )
    (env / "s.toml").write_text(text)
    assert CliRunner().invoke(app, ["validate", "s.toml"]).exit_code == 0


def test_artifact_folders_stay_inside_the_artifacts_folder(tmp_path) -> None:
    root = tmp_path / "runs"
    for name in ("table1", "..", ".", "", "../../etc", "/abs", "a/b", "x" * 500, ".hidden"):
        folder = run_folder(root, name, "0123abcd")
        assert folder.parent.parent == root and folder.parent.name == study_folder(name)
        assert folder.parent.name.startswith("study-") and len(folder.parent.name) == 22
    with pytest.raises(ValueError, match="no hexadecimal hash"):
        run_folder(root, "table1", "../x")


ONE_RUN = """\
name = "one"
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
evaluation = { n = 4, record = 1, strict = false }
[[runs]]
label = "straight"
planner = { name = "straight-line" }
"""


def test_a_study_built_in_code_with_an_unsafe_name_writes_inside_artifacts(tmp_path, monkeypatch) -> None:
    """``Study`` objects are not checked like files: its runs still go under --artifacts."""
    from callosum.framework.runner import run_study
    from callosum.framework.study import load_study

    monkeypatch.chdir(tmp_path)
    (tmp_path / "one.toml").write_text(ONE_RUN)
    bad = load_study(tmp_path / "one.toml").model_copy(update={"name": ".."})
    work = tmp_path / "work"
    work.mkdir()
    counts = run_study(bad, f"sqlite:///{work / 'results.db'}", work / "runs")
    assert counts["finished"] == 1
    (rollouts,) = (work / "runs").rglob("rollouts.rrd")
    assert rollouts.parent.parent.parent == work / "runs" and rollouts.parent.parent.name == study_folder("..")
    assert sorted(p.name for p in work.iterdir()) == ["results.db", "runs"]
    assert not (work / rollouts.parent.name).exists()  # where runs/../KEY would have put it


# --- item 9: problems files

VISUAL = ["plan", "--task", "visual-target", "--planner", "straight-line"]


def _visual(path: Path, n: int = 3, **change) -> Path:
    from callosum.framework.plugins import registry

    reg = registry()
    body, task = reg.get("body", "two-arm-planar").build(), reg.get("task", "visual-target").build(None, two_arm())
    problems = task.sample(body, n, np.random.default_rng(5))
    arrays = {k: problems[k].copy() for k in ("start", "targets", "target_mask")}
    for key, fix in change.items():
        fix(arrays[key])
    np.savez(path, **arrays)
    return path


def _far(targets: np.ndarray) -> None:
    targets[1, 0] = [50.0, 50.0]


def _shared(targets: np.ndarray) -> None:  # both hands on one point, between the shoulders
    targets[0, 0] = targets[0, 1] = [0.5, 1.2]


def test_visual_targets_out_of_reach_or_colliding_are_refused(env) -> None:
    refused(
        [*VISUAL, "--problems", str(_visual(env / "far.npz", targets=_far)), "--out", "o.npz"],
        "far.npz: 'targets' row 1: left hand at (50, 50) out of reach",
    )
    line = refused([*VISUAL, "--problems", str(_visual(env / "two.npz", targets=_shared)), "--out", "o.npz"])
    assert line.startswith(f"{env / 'two.npz'}: 'targets' row 0: the goal posture of its targets")
    assert line.endswith("is a colliding posture (1 row(s))")
    assert not (env / "o.npz").exists()
    good = CliRunner().invoke(app, [*VISUAL, "--problems", str(_visual(env / "ok.npz")), "--out", "o.npz"])
    assert good.exit_code == 0, good.output


def test_a_truncated_archive_and_single_values_are_refused(env) -> None:
    good = env / "good.npz"
    np.savez(good, start=[[89.0, 87.0, 126.0, 99.0]], goal=[[72.0, 63.0, 155.0, 101.0]])
    data = good.read_bytes()
    middle = len(data) // 3
    broken = data[:middle] + bytes(b ^ 0xFF for b in data[middle : middle + 8]) + data[middle + 8 :]
    for content in (data[: len(data) // 2], data[: len(data) - 30], data[:40], broken):
        (env / "cut.npz").write_bytes(content)
        line = refused([*PLAN, "--problems", "cut.npz", "--out", "o.npz"], "cut.npz")
        assert "cannot read" in line or "not an .npz archive" in line, line
    np.savez(env / "zero.npz", start=np.float64(1.0), goal=np.float64(2.0))
    refused([*PLAN, "--problems", "zero.npz", "--out", "o.npz"], "zero.npz: array 'start' is a single value (0-d)")
    np.savez(env / "half.npz", start=[[89.0, 87.0, 126.0, 99.0]], goal=np.float64(2.0))
    refused([*PLAN, "--problems", "half.npz", "--out", "o.npz"], "half.npz: array 'goal' is a single value (0-d)")
    assert not (env / "o.npz").exists()


def test_require_arrays_refuses_single_values() -> None:
    from callosum.plugins.tasks.problems import require_arrays

    with pytest.raises(ValueError, match=r"array 'hold' is a single value \(0-d\); it must have shape \('n',\)"):
        require_arrays({"start": np.zeros((2, 4)), "hold": np.int64(3)}, {"start": (4,), "hold": ()})


# --- item 8: what serve publishes


def test_every_connection_serve_opens_on_the_database_is_read_only(tmp_path) -> None:
    pytest.importorskip("datasette", reason="Datasette is not installed: pip install 'callosum[serve]'")
    import importlib.util
    import sqlite3

    from callosum.framework.store.serve import datasette_args
    from test_serve import write_database

    url = write_database(tmp_path)
    (tmp_path / "meta").mkdir()
    args = datasette_args(url, "127.0.0.1", 8001, tmp_path / "meta")
    assert "--static" not in args  # the database's folder is not mounted
    plugin = Path(args[args.index("--plugins-dir") + 1]) / "callosum_files.py"
    spec = importlib.util.spec_from_file_location("callosum_files", plugin)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    conn = sqlite3.connect(tmp_path / "results.db")  # as Datasette's write connection opens it
    module.prepare_connection(conn, "results")
    with pytest.raises(sqlite3.OperationalError, match="readonly"):
        conn.execute("DELETE FROM runs")
    conn.close()


def test_serve_publishes_the_recorded_files_and_nothing_else(tmp_path) -> None:
    pytest.importorskip("datasette", reason="Datasette is not installed: pip install 'callosum[serve]'")
    from test_serve import free_port, get, write_database

    url = write_database(tmp_path)
    (tmp_path / ".env").write_text("SECRET=1\n")
    (tmp_path / "runs" / "served" / "notes.txt").write_text("not an artifact\n")
    port = free_port()
    proc = subprocess.Popen(
        [str(Path(sys.executable).parent / "callosum"), "serve", "--db", url, "--port", str(port)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    base = f"http://127.0.0.1:{port}"

    def status(path: str) -> int:
        try:
            with urllib.request.urlopen(f"{base}{path}", timeout=5) as response:
                return response.status
        except urllib.error.HTTPError as error:
            return error.code

    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                runs = json.loads(get(f"{base}/results/runs.json?study=served&_shape=array"))
                break
            except (urllib.error.URLError, ConnectionError):
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise AssertionError(f"callosum serve did not start: {proc.stdout.read() if proc.stdout else ''}")
                time.sleep(0.2)
        link = runs[0]["rollouts"]
        assert get(link) == f"recording {runs[0]['run']}"  # a recorded artifact: served
        relative = link.removeprefix(f"{base}/files/")
        for path in (
            ".env",
            "results.db",
            "results.db-wal",
            "runs/served/notes.txt",
            f"runs/served/{runs[0]['run']}",
            f"runs/served/{runs[0]['run']}/../../../.env",
            f"{relative}/../../notes.txt",
            str(tmp_path / ".env").lstrip("/"),
        ):
            assert status(f"/files/{path}") == 404, path
    finally:
        proc.terminate()
        proc.wait(timeout=20)

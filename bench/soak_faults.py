"""Fault soak: two drivers of one 8-run study on one database, one of them killed with
SIGKILL at random moments and restarted, until the study is done; then every invariant
is counted against a clean single-driver run of the same study.

Why: issue 12 asks that runs survive kill -9 and concurrent drivers — each run recorded
once, no duplicate rows, no failed transaction, every stored checksum verifying, and
metrics identical to an undisturbed run. Usage:
    python bench/soak_faults.py [--kills 10] [--db URL] [--n 1500]
(``--db``: an empty database to soak instead of a temporary SQLite file.)

``--case checkpoint`` (issue 33, item 1): a network run's driver is killed mid-training,
one bit of a weight in its latest checkpoint is flipped (0.065 → 2.2e37), and the
restarted driver must say so, resume from the previous checkpoint, and finish with
weights (weights.pt, byte for byte) and metrics identical to an undisturbed run's.

``--case hung-peer`` (issue 33, item 5): ``results`` and ``run`` against a PostgreSQL
server and a dask scheduler on 127.0.0.1 that accept the connection and never answer
(and ones that answer garbage): each must end in one line, exit 1, within its timeout.

``--case full-disk`` (issue 33, item 3; needs root): the database lies on a small tmpfs
that is filled while a driver runs the study; the driver must exit 1 with one line, no
traceback, no run left ``running``, no file in place without its row; once the space is
freed a rerun finishes the study, with metrics identical to an undisturbed run's.

``--case busy-lock`` (issue 33, item 6): two drivers, on two hosts as far as their claims
tell, run the study while another client holds the database's write lock for three
stale-claim limits; no run may be computed twice and no computed result dropped.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import random
import sqlite3
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT  # noqa: F401  (puts the repo on sys.path)

from sqlalchemy import func, select  # noqa: E402
from sqlalchemy.orm import Session  # noqa: E402

from callosum.framework.store import db, results  # noqa: E402
from callosum.framework.study.names import study_folder  # noqa: E402

CALLOSUM = Path(sys.executable).parent / "callosum"
STUDY = """\
name = "soak"
seed = 12
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
evaluation = { n = N, record = 5 }
[[runs]]
label = "nf1"
[sweep]
"seed" = [1, 2, 3, 4, 5, 6, 7, 8]
"""
TIMINGS = {"plan_ms_per_task"}


def driver(folder: Path, url: str) -> subprocess.Popen:
    return subprocess.Popen(
        [str(CALLOSUM), "run", "soak.toml", "--db", url],
        cwd=folder,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def tidy(url: str):
    frame = results.metrics("soak", db=url)
    frame = frame[~frame.name.isin(TIMINGS)]
    return frame[["run", "name", "step", "value"]].sort_values(["run", "name", "step"]).reset_index(drop=True)


CHECKPOINT_STUDY = """\
name = "soak-checkpoint"
seed = 5
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
evaluation = { n = 50, record = 0, strict = false }
[[runs]]
label = "net"
architecture = { name = "feedforward", hidden = [64, 64] }
training = { trajectories = 300, epochs = 12, patience = 12, batch_size = 64 }
"""
CHECKPOINT_TIMINGS = {"train_seconds", "samples_per_s", "evaluation_seconds", "rollouts_per_s"}


def checkpoint_case() -> None:
    """Kill a driver mid-training, flip bit 30 of one weight in the latest checkpoint,
    restart it; print what it said and whether it ended where a clean run does."""
    from callosum.framework.learn.checkpoints import CHECKPOINT_HEADER, previous_checkpoint, read_checkpoint

    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "s.toml").write_text(CHECKPOINT_STUDY)

        def start(name: str) -> subprocess.Popen:  # a cache of its own: each driver trains
            env = {**os.environ, "CALLOSUM_CACHE": str(folder / f"cache-{name}")}
            argv = [str(CALLOSUM), "run", "s.toml", "--db", f"sqlite:///{folder / name}.db", "--artifacts", name]
            return subprocess.Popen(
                argv, cwd=folder, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
            )

        clean = start("clean")
        assert clean.wait() == 0, clean.communicate()[0]
        first = start("soak")
        run_dirs = folder / "soak" / study_folder("soak-checkpoint")
        deadline = time.monotonic() + 300
        while not list(run_dirs.glob("*/checkpoint.pt.prev")) and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        first.kill()  # SIGKILL: mid-training, two epochs' checkpoints on disk
        first.communicate()
        (run_dir,) = list(run_dirs.iterdir())
        latest = run_dir / "checkpoint.pt"
        victim = latest if latest.exists() else previous_checkpoint(latest)  # killed between its two renames
        state = read_checkpoint(victim)
        epoch = state["state"]["epoch"]
        name, weight = max(state["model"].items(), key=lambda kv: kv[1].numel())
        blob = bytearray(victim.read_bytes())
        at = bytes(blob).find(weight.contiguous().numpy().tobytes()[:16], len(CHECKPOINT_HEADER))
        blob[at + 3] ^= 0x40  # bit 30: the exponent's top bit
        (flipped,) = struct.unpack("<f", bytes(blob[at : at + 4]))
        victim.write_bytes(bytes(blob))
        second = start("soak")
        said = second.communicate()[0]
        lines = [line for line in said.splitlines() if "checkpoint" in line.lower() and "resum" in line.lower()]

        def weights(name: str) -> str:
            (path,) = list((folder / name / study_folder("soak-checkpoint")).glob("*/weights.pt"))
            return hashlib.sha256(path.read_bytes()).hexdigest()

        def tidy(name: str):
            frame = results.metrics("soak-checkpoint", db=f"sqlite:///{folder / name}.db")
            frame = frame[~frame.name.isin(CHECKPOINT_TIMINGS)]
            return frame[["run", "name", "step", "value"]].sort_values(["run", "name", "step"]).reset_index(drop=True)

        same_weights = second.returncode == 0 and weights("soak") == weights("clean")
        print(
            f"checkpoint case: driver killed after epoch {epoch}; {victim.name}: {name}[0] "
            f"{weight.view(-1)[0].item():.4g} -> {flipped:.3g}; restarted driver exit {second.returncode}, said:"
        )
        for line in lines:
            print(f"  {line.strip()}")
        print(
            f"weights.pt identical to an undisturbed run's: {same_weights} (sha256 {weights('clean')[:12]}…); "
            f"metrics identical: {second.returncode == 0 and tidy('soak').equals(tidy('clean'))}; "
            f"{time.monotonic() - t0:.0f} s"
        )


HUNG_STUDY = """\
name = "soak-hung"
{executor}
[defaults]
body = {{ name = "two-arm-planar" }}
task = {{ name = "posture-to-posture" }}
planner = {{ name = "straight-line" }}
evaluation = {{ n = 4, record = 0, strict = false }}
"""
HUNG_TIMEOUT_S = 2


class _Peer:
    """A server on 127.0.0.1 that accepts up to ``most`` connections (or, ``garbage``,
    answers each with bytes no protocol expects) and otherwise never answers, for at most
    ``life_s`` seconds."""

    def __init__(self, garbage: bool = False, most: int = 64, life_s: float = 300.0) -> None:
        import socket
        import threading

        self.server = socket.create_server(("127.0.0.1", 0))
        self.server.settimeout(0.1)
        self.port = self.server.getsockname()[1]
        self.stop, self.held = threading.Event(), []
        deadline = time.monotonic() + life_s

        def accept() -> None:
            while not self.stop.is_set() and time.monotonic() < deadline and len(self.held) < most:
                try:
                    conn = self.server.accept()[0]
                except socket.timeout:
                    continue
                if garbage:
                    conn.sendall(b"\xff" * 64)
                self.held.append(conn)
            for conn in self.held:
                conn.close()
            self.server.close()

        self.thread = threading.Thread(target=accept, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)


def hung_peer_case() -> None:
    """Every command that reaches a peer, against one that accepts the connection and never
    answers (a PostgreSQL server, a dask scheduler) and one that answers garbage: each must
    end within its timeout (here 2 s) plus startup, in one line, exit 1, writing nothing."""
    hung, garbage = _Peer(), _Peer(garbage=True)
    env = {**os.environ, "CALLOSUM_DB_TIMEOUT": str(HUNG_TIMEOUT_S)}
    t0, failures, rows = time.monotonic(), 0, []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp)
            (folder / "s.toml").write_text(HUNG_STUDY.format(executor=""))
            for peer, kind in ((hung, "silent"), (garbage, "garbage")):
                scheduler = f'executor = {{ name = "dask", address = "tcp://127.0.0.1:{peer.port}", timeout = 2 }}'
                (folder / f"dask-{kind}.toml").write_text(HUNG_STUDY.format(executor=scheduler))
            cases = []
            for peer, kind in ((hung, "silent"), (garbage, "garbage")):
                url = f"postgresql+psycopg://nobody@127.0.0.1:{peer.port}/nothing"
                cases += [
                    (f"{kind} database: results", ["results", "--db", url]),
                    (f"{kind} database: results STUDY", ["results", "soak-hung", "--db", url]),
                    (f"{kind} database: run", ["run", "s.toml", "--db", url]),
                    (f"{kind} scheduler: run", ["run", f"dask-{kind}.toml", "--db", "sqlite:///dask.db"]),
                ]
            for name, argv in cases:
                started = time.monotonic()
                try:
                    done = subprocess.run(
                        [str(CALLOSUM), *argv], cwd=folder, env=env, capture_output=True, text=True, timeout=120
                    )
                    code, said = done.returncode, (done.stdout + done.stderr).strip().splitlines()
                except subprocess.TimeoutExpired:
                    code, said = None, ["(still waiting after 120 s: killed)"]
                took = time.monotonic() - started
                ok = code == 1 and len(said) == 1 and "Traceback" not in said[0]
                failures += not ok
                rows.append((name, code, took, len(said), said[-1] if said else ""))
            ours = {"s.toml", "dask.db", "dask-silent.toml", "dask-garbage.toml"}
            written = sorted(p.name for p in folder.iterdir() if p.name not in ours)
    finally:
        hung.close()
        garbage.close()
    for name, code, took, lines, last in rows:
        print(f"{name:34s} exit {code} in {took:5.1f} s, {lines} line(s): {last}")
    print(
        f"hung-peer case: {len(rows) - failures}/{len(rows)} ended with one line and exit 1 "
        f"(timeouts {HUNG_TIMEOUT_S} s); longest {max(r[2] for r in rows):.1f} s; files written beside the "
        f"study besides the dask runs' database: {written or 'none'}; {time.monotonic() - t0:.0f} s"
    )


LAUNCHER = """\
import os, sys
from callosum.framework import runner
from callosum.framework.store import engines, retry
runner.STALE_AFTER_S = float(os.environ.get("SOAK_STALE_S", runner.STALE_AFTER_S))
runner.HEARTBEAT_S = float(os.environ.get("SOAK_HEARTBEAT_S", runner.HEARTBEAT_S))
retry.FULL_RETRY_S = float(os.environ.get("SOAK_FULL_RETRY_S", retry.FULL_RETRY_S))
engines.BUSY_TIMEOUT_MS = int(os.environ.get("SOAK_BUSY_MS", engines.BUSY_TIMEOUT_MS))
if os.environ.get("SOAK_HOST"):  # a driver on another machine, as far as claims can tell
    real = os.uname()
    fake = os.uname_result((real.sysname, os.environ["SOAK_HOST"], real.release, real.version, real.machine))
    os.uname = lambda: fake
if __name__ == "__main__":  # not in spawned pool workers
    from callosum.framework.cli import app
    app(sys.argv[1:], prog_name="callosum")
"""


def launched(folder: Path, url: str, **env: str) -> subprocess.Popen:
    """A driver of ``soak.toml`` whose claim timings, full-disk retries or host name the
    environment sets (LAUNCHER)."""
    (folder / "launch.py").write_text(LAUNCHER)
    return subprocess.Popen(
        [sys.executable, "launch.py", "run", "soak.toml", "--db", url, "--artifacts", "runs"],
        cwd=folder,
        env={**os.environ, **env},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _clean_run(folder: Path, n: int) -> str:
    """The study run undisturbed, for the metrics to compare with; its database URL."""
    (folder / "soak.toml").write_text(STUDY.replace("N", str(n)))
    clean = f"sqlite:///{folder / 'clean.db'}"
    done = subprocess.run(
        [str(CALLOSUM), "run", "soak.toml", "--db", clean, "--artifacts", "clean"], cwd=folder, capture_output=True
    )
    assert done.returncode == 0, done.stdout
    return clean


def _count(path: Path, query: str) -> int:
    """``query``'s count on the SQLite file at ``path``; 0 before its tables exist."""
    connection = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=60)
    try:
        return int(connection.execute(query).fetchone()[0])
    except sqlite3.OperationalError:
        return 0
    finally:
        connection.close()


def _state(url: str, folder: Path) -> dict[str, object]:
    """What the database and the artifacts folder hold: statuses, claims, files in place
    without a recorded row, recorded files missing or changed, attempt folders left."""
    engine = db.connect(url, write=False)
    try:
        with Session(engine) as session:
            runs = list(session.scalars(select(db.RunRow)))
            claims = session.scalar(select(func.count()).select_from(db.ClaimRow))
            artifacts = list(session.scalars(select(db.ArtifactRow)))
        resolve = db.path_resolver(engine)
    finally:
        engine.dispose()
    recorded = {resolve(a.path).resolve(): a.sha256 for a in artifacts}
    in_place = {p.resolve() for p in folder.glob(f"runs/{study_folder('soak')}/*/*") if p.is_file()}
    statuses = [r.status for r in runs]
    return {
        "runs": {status: statuses.count(status) for status in sorted(set(statuses))},
        "claims": claims,
        "files without a row": len(in_place - set(recorded)),
        "rows without their file": sum(not p.is_file() or db.file_sha256(p) != sha for p, sha in recorded.items()),
        "attempt folders": len(list(folder.glob(f"runs/{study_folder('soak')}/*/attempt-*"))),
    }


def full_disk_case(n: int) -> None:
    """Fill the small file system under the database while a driver runs the study; then
    free the space and rerun. Prints what the driver said and what was left."""
    if os.geteuid() != 0:
        print("full-disk: skipped (mounting a small tmpfs for the database needs root)")
        return
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        clean = _clean_run(folder, n)
        disk = folder / "dbdisk"
        disk.mkdir()
        subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(disk)], check=True)
        try:
            path = disk / "soak.db"
            url = f"sqlite:///{path}"
            first = launched(folder, url, SOAK_FULL_RETRY_S="5")
            query = "SELECT count(*) FROM runs WHERE status = 'finished'"
            while first.poll() is None and not (path.exists() and _count(path, query) >= 2):
                time.sleep(0.2)
            done_before = _count(path, query)
            filler = os.open(disk / "filler", os.O_WRONLY | os.O_CREAT)
            for size in (1 << 16, 512):  # the disk is full from here on
                try:
                    while True:
                        os.write(filler, b"\0" * size)
                except OSError:
                    pass
            os.close(filler)
            out = first.communicate(timeout=600)[0]
            lines = out.strip().splitlines()
            said = [line for line in lines if not line.startswith(("run ", "database full", "heartbeat failed"))]
            full_state = _state(url, folder)
            (disk / "filler").unlink()  # space freed
            second = launched(folder, url)
            again = second.communicate(timeout=600)[0].strip().splitlines()
            final = _state(url, folder)
            identical = tidy(url).equals(tidy(clean))
        finally:
            subprocess.run(["umount", "-l", str(disk)])
    print(
        f"full-disk: {done_before} runs finished before the disk filled; the driver exited {first.returncode} "
        f"saying {said!r} (traceback: {'Traceback' in out}; retry notes {sum('database full' in x for x in lines)}); "
        f"left {full_state}; the rerun exited {second.returncode} ({again[-1:]!r}) and left {final}; "
        f"metrics identical to an undisturbed run: {identical}; {time.monotonic() - t0:.0f} s"
    )


def busy_lock_case(n: int, stale_s: float = 6.0, hold_s: float = 20.0, episodes: int = 3) -> None:
    """Two drivers (one on a pretended host) run the study; whenever both hold claims,
    another client holds the write lock for ``hold_s`` > 3 x ``stale_s`` (the stale-claim
    limit), ``episodes`` times. Heartbeats every 3 s and a 2 s busy timeout make them
    fail on the lock, so that the race a release starts is run often."""
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        clean = _clean_run(folder, n)
        path = folder / "soak.db"
        url = f"sqlite:///{path}"
        env = {"SOAK_STALE_S": str(stale_s), "SOAK_HEARTBEAT_S": "3", "SOAK_BUSY_MS": "2000"}
        drivers = [launched(folder, url, **env), launched(folder, url, SOAK_HOST="soak-elsewhere", **env)]
        query = "SELECT count(DISTINCT owner) FROM run_claims"
        held = 0
        while held < episodes and all(d.poll() is None for d in drivers):
            if not (path.exists() and _count(path, query) >= 2):
                time.sleep(0.1)
                continue
            time.sleep(1.0)
            holder = sqlite3.connect(path, isolation_level=None)
            holder.execute("BEGIN IMMEDIATE")  # every driver's heartbeat and record now waits
            time.sleep(hold_s)
            holder.execute("COMMIT")
            holder.close()
            held += 1
            time.sleep(2.0)
        outs = [d.communicate(timeout=600)[0] for d in drivers]
        computed = sum(out.count(": finished") for out in outs)
        dropped = sum(out.count("not recorded") for out in outs)
        state = _state(url, folder)
        identical = tidy(url).equals(tidy(clean))
    print(
        f"busy-lock: lock held {held} x {hold_s:.0f} s (stale-claim limit {stale_s:.0f} s) while both drivers "
        f"held claims; "
        f"exits {[d.returncode for d in drivers]}; runs computed {computed + dropped} times for 8; results dropped "
        f"('not recorded') {dropped}; tracebacks {sum('Traceback' in out for out in outs)}; left {state}; "
        f"metrics identical to an undisturbed run: {identical}; {time.monotonic() - t0:.0f} s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--n", type=int, default=1500, help="tasks planned per run")
    parser.add_argument("--db", default=None, help="an empty database to soak (default: a temporary SQLite file)")
    parser.add_argument(
        "--case",
        choices=["drivers", "checkpoint", "hung-peer", "full-disk", "busy-lock"],
        default="drivers",
        help="drivers: the two-driver kill soak (default); checkpoint: a bit flipped in a checkpoint (issue 33); "
        "hung-peer: a database server and a dask scheduler that accept and never answer (issue 33)"
        "; full-disk: the database's disk fills mid-study; busy-lock: a lock held past the stale-claim limit (issue 33)",
    )
    args = parser.parse_args()
    if args.case in ("full-disk", "busy-lock"):  # issue 33, items 3 and 6
        (full_disk_case if args.case == "full-disk" else busy_lock_case)(args.n)
        return
    if args.case == "hung-peer":
        hung_peer_case()
        return
    if args.case == "checkpoint":
        checkpoint_case()
        return
    rng = random.Random(12)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "soak.toml").write_text(STUDY.replace("N", str(args.n)))
        clean = f"sqlite:///{folder / 'clean.db'}"
        assert (
            subprocess.run(
                [str(CALLOSUM), "run", "soak.toml", "--db", clean, "--artifacts", "clean"],
                cwd=folder,
                capture_output=True,
            ).returncode
            == 0
        )
        url = args.db or f"sqlite:///{folder / 'soak.db'}"
        drivers, kills, bad_exits, busy = [driver(folder, url), driver(folder, url)], 0, [], 0
        t0 = time.monotonic()
        while kills < args.kills and any(d.poll() is None for d in drivers):
            time.sleep(rng.uniform(1.5, 5.0))
            live = [i for i, d in enumerate(drivers) if d.poll() is None]
            if not live:
                break
            i = rng.choice(live)
            drivers[i].kill()
            drivers[i].communicate()  # reaped, as a shell would
            kills += 1
            drivers[i] = driver(folder, url)
        for d in drivers:  # let the last two finish the study
            out = d.communicate()[0]
            busy += out.count("database busy")
            if d.returncode != 0:
                bad_exits.append((d.returncode, out.strip().splitlines()[-1:]))
        wall = time.monotonic() - t0

        engine = db.connect(url)
        with Session(engine) as session:
            runs = list(session.scalars(select(db.RunRow)))
            duplicates = session.scalar(
                select(func.count()).select_from(
                    select(db.MetricRow.run_id, db.MetricRow.name, db.MetricRow.step)
                    .group_by(db.MetricRow.run_id, db.MetricRow.name, db.MetricRow.step)
                    .having(func.count() > 1)
                    .subquery()
                )
            )
            artifacts = list(session.scalars(select(db.ArtifactRow)))
            claims = session.scalar(select(func.count()).select_from(db.ClaimRow))
        verified = sum(db.file_sha256(folder / a.path) == a.sha256 for a in artifacts if (folder / a.path).exists())
        leftovers = list(folder.glob(f"runs/{study_folder('soak')}/*/attempt-*"))
        identical = tidy(url).equals(tidy(clean))
        engine.dispose()
        finished = sum(r.status == "finished" for r in runs)
        print(
            f"kills survived: {kills}; runs finished {finished}/8, rows {len(runs)} (duplicate metric rows "
            f"{duplicates}); failed runs {sum(r.status == 'failed' for r in runs)}; failed transactions / bad "
            f"driver exits {len(bad_exits)} {bad_exits or ''}; checksums verified {verified}/{len(artifacts)}; "
            f"claims left {claims}; attempt folders left {len(leftovers)}; lock waits retried {busy}; metrics "
            f"identical to an undisturbed run: {identical}; {wall:.0f} s"
        )


if __name__ == "__main__":
    main()

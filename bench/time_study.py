"""A whole study from empty caches, timed: issue 31's wall and memory targets.

Why: the tables' targets are wall times of whole studies (Table 1 ≤ 600 s, Table 2 ≤
2,700 s, from empty caches), and this machine's speed drifts up to 2x from day to day.
So a wall is only read beside the machine's speed measured in the same run, before and
after (``bench_tables.speed_index``: the Fig. 16 teacher planning and ensemble step).

``run`` runs ``callosum run STUDY`` with ``CALLOSUM_CACHE`` and the results database in a
fresh folder, writes every output line stamped with the clock (``log``), the start and
end (``start``, ``end``), every process's peak resident set (VmHWM, sampled every 2 s:
``rss.log``, the driver's pid in ``driver``) and the speed (``speed``), then ``report``s.
``report FOLDER`` prints the summary of such a folder again: wall, target, runs, each
run's time before its evaluation (training its row, or waiting on it), peaks and, with
``--compare-bundle``, whether every metric equals the reference bundle's same runs.

    .venv/bin/python bench/time_study.py run studies/tables/table1.toml --target 600 --compare-bundle
    .venv/bin/python bench/time_study.py run studies/tables/table2.toml --target 2700 --compare-bundle
    .venv/bin/python bench/time_study.py report /tmp/callosum-time-XXXX --target 600

Linux only (/proc). One heavy job at a time: the study uses every core it is given.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from _common import ROOT

LINE = re.compile(r"^(\d\d):(\d\d):(\d\d) (.*)$")
RUN_LINE = re.compile(r"^run ([0-9a-f]{16}) (.*?): (.*)$")
STUDY_LINE = re.compile(r"^study '([^']+)': (\d+) finished, (\d+) failed")
TRAINED_OVER = 30.0  # s before its evaluation: a run that trained its row or waited on it


@dataclass(frozen=True)
class Span:
    """One run's lines: its label, first line, first evaluation line and last line (s
    after the study's start)."""

    label: str
    first: float
    evaluation: float | None
    last: float


def stamped(lines: list[str]) -> list[tuple[float, str]]:
    """(seconds since the first line, text) of ``HH:MM:SS text`` lines; the clock may
    pass midnight."""
    out: list[tuple[float, str]] = []
    day, last = 0, None
    for line in lines:
        m = LINE.match(line)
        if not m:
            continue
        t = int(m[1]) * 3600 + int(m[2]) * 60 + int(m[3])
        if last is not None and t + day < last:
            day += 86400
        last = t + day
        out.append((float(last), m[4]))
    t0 = out[0][0] if out else 0.0
    return [(t - t0, text) for t, text in out]


def spans(lines: list[tuple[float, str]]) -> dict[str, Span]:
    """Each run key's span, in the order the runs first speak."""
    out: dict[str, Span] = {}
    for t, text in lines:
        m = RUN_LINE.match(text)
        if not m:
            continue
        key, label, said = m[1], m[2], m[3]
        old = out.get(key, Span(label, t, None, t))
        evaluation = old.evaluation
        if evaluation is None and ("evaluation problems" in said or "planning them with" in said):
            evaluation = t
        out[key] = Span(label, old.first, evaluation, t)
    return out


def peaks(folder: Path) -> tuple[int, int]:
    """(the largest peak RSS of a worker, the driver's), kB, from ``rss.log``."""
    driver = (folder / "driver").read_text().strip() if (folder / "driver").is_file() else ""
    worst: dict[str, int] = {}
    for line in (folder / "rss.log").read_text().splitlines() if (folder / "rss.log").is_file() else []:
        pid, kb = line.split()
        worst[pid] = max(worst.get(pid, 0), int(kb))
    return max((v for k, v in worst.items() if k != driver), default=0), worst.get(driver, 0)


def summary_line(lines: list[tuple[float, str]]) -> re.Match[str] | None:
    """The study's last line: its name, runs finished and failed."""
    return next((m for m in (STUDY_LINE.match(text) for _, text in lines) if m), None)


def report(folder: Path, target: float | None, bundle_study: str | None) -> int:
    """Print the folder's summary; non-zero when the study failed or a metric differs."""
    missing = [name for name in ("log", "start", "end") if not (folder / name).is_file()]
    if missing:
        raise SystemExit(f"{folder}: no {', '.join(missing)} (not a timed run's folder, or a run that never ended)")
    log = (folder / "log").read_text().splitlines()
    lines = stamped(log)
    wall = float((folder / "end").read_text()) - float((folder / "start").read_text())
    study = summary_line(lines)
    rc = next((int(line.split()[1]) for line in log if line.startswith("rc ")), None)
    if (folder / "speed").is_file():
        for line in (folder / "speed").read_text().splitlines():
            when, teacher_s, ms = line.split()
            print(
                f"machine speed {when}: Fig. 16 teacher set {float(teacher_s):.1f} s, ensemble step {float(ms):.2f} ms"
            )
    said = f"{study[2]} finished, {study[3]} failed" if study else "no summary line"
    print(f"study {study[1] if study else '?'} ({folder}): {said}, exit code {rc}")
    verdict = ""
    if target is not None:
        verdict = f"; target {target:,.0f} s: " + ("met" if wall <= target else f"missed by {wall - target:,.0f} s")
    print(f"wall {wall:,.0f} s ({wall / 60:.1f} min){verdict}")
    worker, driver = peaks(folder)
    print(f"peak RSS: a worker {worker:,} kB, the driver {driver:,} kB")
    for key, s in spans(lines).items():
        if s.evaluation is not None and s.evaluation - s.first >= TRAINED_OVER:
            print(
                f"  run {key[:8]} {s.label}: {s.evaluation - s.first:,.0f} s before its evaluation (training, or "
                f"waiting on its row's training), lines {s.first:,.0f}-{s.last:,.0f} s"
            )
    status = 0 if rc == 0 and study and study[3] == "0" else 1
    if bundle_study is not None:  # "": the bundle's study of the same name
        if study is None:
            raise SystemExit(
                f"{folder / 'log'}: no study summary line to compare with the bundle (did the run finish?)"
            )
        status |= compare_with_bundle(folder / "results.db", bundle_study or study[1], study[1])
    return status


def compare_with_bundle(db: Path, bundle_study: str, ours: str) -> int:
    """bit_identity's comparison of every metric with the bundle's runs of the same label and seed."""
    import bit_identity

    import callosum

    engine = callosum.reference_db()
    if engine is None:
        print("no reference bundle installed: nothing to compare with")
        return 1
    with engine.connect() as connection:  # the expanded database's file: sqlite's own list of its files
        expanded = Path(connection.exec_driver_sql("pragma database_list").fetchone()[2])
    theirs, mine = durations(expanded, bundle_study), durations(db, ours)
    for (label, seed), seconds in mine.items():
        if seconds >= TRAINED_OVER and (label, seed) in theirs:
            was = theirs[(label, seed)]
            print(f"  {label}, seed {seed}: {seconds:,.0f} s against the bundle's {was:,.0f} s ({seconds / was:.2f}x)")
    return bit_identity.compare_databases(expanded, db, bundle_study, ours)


def durations(db: Path, study: str) -> dict[tuple[str, int], float]:
    """(label, seed) → the run's recorded duration in a results database's study."""
    query = (
        "select r.label, r.seed, r.duration_s from runs r join study_runs sr on sr.key = r.key"
        " join studies s on s.id = sr.study_id where s.name = ? and r.duration_s is not null"
    )
    with sqlite3.connect(db) as connection:
        return {(label, seed): float(d) for label, seed, d in connection.execute(query, (study,))}


def sample_rss(root: int, out: Path, stop: threading.Event) -> None:
    """At once and then every 2 s, ``root`` and each live descendant: ``pid VmHWM-kB``."""
    while True:
        children: dict[int, list[int]] = {}
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
        todo, lines = [root], []
        while todo:
            pid = todo.pop()
            todo += children.get(pid, [])
            try:
                hwm = next(x for x in Path(f"/proc/{pid}/status").read_text().splitlines() if x.startswith("VmHWM"))
            except (OSError, StopIteration):
                continue
            lines.append(f"{pid} {hwm.split()[1]}\n")
        with out.open("a") as f:
            f.writelines(lines)
        if stop.wait(2.0):
            return


def speed(folder: Path, when: str) -> None:
    """The machine's speed (``bench_tables.speed_index``) in a fresh process, as before
    and after alike: in this one, the second call would skip the imports the first paid."""
    args = [sys.executable, str(Path(__file__).with_name("bench_tables.py")), "--speed-index"]
    done = subprocess.run(args, capture_output=True, text=True, check=False)
    if done.returncode:
        raise SystemExit(f"the machine's speed could not be measured:\n{done.stderr[-2000:]}")
    teacher_s, ms = json.loads(done.stdout.strip().splitlines()[-1])
    with (folder / "speed").open("a") as f:
        f.write(f"{when} {teacher_s:.3f} {ms:.4f}\n")


def run(study: Path, folder: Path, measure_speed: bool) -> None:
    """The study from empty caches into ``folder`` (see the module docstring)."""
    folder.mkdir(parents=True, exist_ok=True)
    if any(folder.iterdir()):
        raise SystemExit(f"{folder}: not empty (a timed run starts from empty caches)")
    if measure_speed:
        speed(folder, "before")
    env = os.environ | {"CALLOSUM_CACHE": str(folder / "cache"), "PYTHONUNBUFFERED": "1"}
    args = [str(Path(sys.executable).with_name("callosum")), "run", str(study.resolve())]
    args += ["--db", f"sqlite:///{folder / 'results.db'}", "--artifacts", str(folder / "runs")]
    (folder / "start").write_text(f"{time.time()}\n")
    child = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    (folder / "driver").write_text(f"{child.pid}\n")
    stop = threading.Event()
    sampler = threading.Thread(target=sample_rss, args=(child.pid, folder / "rss.log", stop), daemon=True)
    sampler.start()
    assert child.stdout is not None
    with (folder / "log").open("w") as log:
        for line in child.stdout:
            text = f"{time.strftime('%H:%M:%S')} {line.rstrip()}"
            log.write(text + "\n")
            log.flush()
            if "elapsed" not in line:  # the stage lines; progress lines go to the log alone
                print(text, flush=True)
        log.write(f"rc {child.wait()}\n")
    (folder / "end").write_text(f"{time.time()}\n")
    stop.set()
    sampler.join()
    if measure_speed:
        speed(folder, "after")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a study from empty caches, then report")
    r.add_argument("study", type=Path)
    r.add_argument("--folder", type=Path, help="an empty folder for it (default: a new temporary one, kept)")
    r.add_argument("--no-speed", action="store_true", help="skip the machine speed before and after (~25 s each)")
    s = sub.add_parser("report", help="the summary of a timed run's folder")
    s.add_argument("folder", type=Path)
    for q in (r, s):
        q.add_argument("--target", type=float, help="the wall target, seconds")
        q.add_argument(
            "--compare-bundle",
            nargs="?",
            const="",
            metavar="STUDY",
            help="compare every metric with the reference bundle's same runs (of STUDY; default: the study's name)",
        )
    a = p.parse_args()
    if a.command == "run":
        if not a.study.is_file():
            p.error(f"{a.study}: no such study file")
        folder = a.folder or Path(tempfile.mkdtemp(prefix="callosum-time-"))
        run(a.study, folder, not a.no_speed)
    else:
        folder = a.folder
    return report(folder, a.target, a.compare_bundle)


if __name__ == "__main__":
    sys.exit(main())

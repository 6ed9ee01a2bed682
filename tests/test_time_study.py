"""bench/time_study.py (issue 31's whole-study timings): its summary of a known folder,
and a small study run end to end through it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).parents[1] / "bench" / "time_study.py"

LOG = """\
23:59:50 studies/x.toml: loading the study and its plugins…
23:59:52 run 0123456789abcdef posture-to-posture: training its feedforward network (or loading it from the cache)…
00:00:10 run fedcba9876543210 straight line: planning them with straight-line…
00:00:12 run fedcba9876543210 straight line: finished
00:01:40 run 0123456789abcdef posture-to-posture: sampling 10000 evaluation problems (posture-to-posture)…
00:01:55 run 0123456789abcdef posture-to-posture: finished
00:01:56 study 'x': 2 finished, 0 failed, 0 already done
rc 0
"""


def summary(folder: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(SCRIPT), "report", str(folder), *args], capture_output=True, text=True, timeout=60
    )


def test_the_report_of_a_known_folder(tmp_path):
    (tmp_path / "log").write_text(LOG)
    (tmp_path / "start").write_text("1000.0\n")
    (tmp_path / "end").write_text("1126.5\n")
    (tmp_path / "driver").write_text("7\n")
    (tmp_path / "rss.log").write_text("7 900\n8 1000\n9 2500\n8 3000\n7 950\n")
    (tmp_path / "speed").write_text("before 7.8 5.48\nafter 8.2 5.9\n")
    done = summary(tmp_path, "--target", "120")
    assert done.returncode == 0, done.stderr
    out = done.stdout
    assert "study x (" in out and "2 finished, 0 failed, exit code 0" in out
    assert "wall 126 s (2.1 min); target 120 s: missed by 6 s" in out
    assert "peak RSS: a worker 3,000 kB, the driver 950 kB" in out
    # the trainer's span crosses midnight: 23:59:52 to 00:01:40 is 108 s; the planner run's 0 s is no training
    assert "run 01234567 posture-to-posture: 108 s before its evaluation" in out and "lines 2-125 s" in out
    assert "straight line" not in out.split("peak RSS")[1]
    assert "machine speed before: Fig. 16 teacher set 7.8 s, ensemble step 5.48 ms" in out
    assert "met" in summary(tmp_path, "--target", "127").stdout.split("wall")[1].splitlines()[0]


def test_a_folder_without_a_finished_run_is_one_line(tmp_path):
    (tmp_path / "log").write_text(LOG)
    done = summary(tmp_path)
    assert done.returncode == 1 and done.stderr.strip().endswith(
        "no start, end (not a timed run's folder, or a run that never ended)"
    )
    assert "Traceback" not in done.stderr


def test_a_failed_study_reports_non_zero(tmp_path):
    (tmp_path / "log").write_text(LOG.replace("2 finished, 0 failed", "1 finished, 1 failed").replace("rc 0", "rc 1"))
    (tmp_path / "start").write_text("0\n")
    (tmp_path / "end").write_text("1\n")
    assert summary(tmp_path).returncode == 1


STUDY = """\
name = "timed"
seed = 0

[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "straight-line" }
evaluation = { n = 200, record = 0 }

[executor]
name = "local"
workers = 2  # a pool of processes: the sampler must find the driver's descendants

[[runs]]
label = "straight line"

[sweep]
seed = [0, 1]
"""


def test_a_small_study_runs_timed_from_empty_caches(tmp_path):
    (tmp_path / "timed.toml").write_text(STUDY)
    folder = tmp_path / "timing"
    timed = [sys.executable, str(SCRIPT), "run", str(tmp_path / "timed.toml"), "--folder", str(folder), "--no-speed"]
    done = subprocess.run(timed, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "study timed (" in done.stdout and "2 finished, 0 failed, exit code 0" in done.stdout
    assert (folder / "results.db").is_file() and "study 'timed': 2 finished" in (folder / "log").read_text()
    peaks = done.stdout.split("peak RSS: a worker ")[1].split(" kB")
    worker, driver = int(peaks[0].replace(",", "")), int(peaks[1].split("the driver ")[1].replace(",", ""))
    assert worker > 10_000 and driver > 10_000  # it read the driver and its pool (Python alone is ~10 MB)
    again = subprocess.run(timed, capture_output=True, text=True, timeout=60)
    assert again.returncode != 0 and "not empty" in again.stderr

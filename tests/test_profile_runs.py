"""bench/profile_runs.py (issue 31's phase profile) runs end to end at smoke-test size.

In a subprocess: the profile monkeypatches framework functions for its whole process."""

import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).parents[1] / "bench" / "profile_runs.py"


def test_quick_profile_of_one_run_prints_its_phase_table():
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--runs", "0"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stdout + done.stderr
    lines = done.stdout.splitlines()
    assert lines[-1].startswith("where the time goes: table1 p2p: ")
    seconds = next(line for line in lines if line.startswith("table1 p2p ") and "100.0" not in line)
    percent = next(line for line in lines if line.startswith("table1 p2p ") and line.rstrip().endswith("100.0"))
    # every phase, other and wall; the phases and other add up to the wall
    cells = [float(v) for v in percent.split()[2:]]
    assert len(cells) == 14 and abs(sum(cells[:-1]) - 100.0) < 0.5, percent
    wall = float(seconds.split()[-1])
    assert wall > 0 and cells[4] > 0, percent  # minibatch steps were timed (a share: at this size < 0.05 s)

"""Fault soak: two drivers of one 8-run study on one database, one of them killed with
SIGKILL at random moments and restarted, until the study is done; then every invariant
is counted against a clean single-driver run of the same study.

Why: issue 12 asks that runs survive kill -9 and concurrent drivers — each run recorded
once, no duplicate rows, no failed transaction, every stored checksum verifying, and
metrics identical to an undisturbed run. Usage:
    python bench/soak_faults.py [--kills 10] [--db URL] [--n 1500]
(``--db``: an empty database to soak instead of a temporary SQLite file.)
"""

from __future__ import annotations

import argparse
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT  # noqa: F401  (puts the repo on sys.path)

from sqlalchemy import func, select  # noqa: E402
from sqlalchemy.orm import Session  # noqa: E402

from callosum.framework.store import db, results  # noqa: E402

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--n", type=int, default=1500, help="tasks planned per run")
    parser.add_argument("--db", default=None, help="an empty database to soak (default: a temporary SQLite file)")
    args = parser.parse_args()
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
        leftovers = list(folder.glob("runs/soak/*/attempt-*"))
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

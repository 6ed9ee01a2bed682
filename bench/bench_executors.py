"""Executors at scale: one 8-run planner study through ``local`` (1 and 2 workers) and
``dask`` (a 2-worker LocalCluster), each into a fresh database, timed in this run.

Why: the dask executor's promise is that a cluster costs little over a local pool; its
per-run overhead (scheduling, shipping the job and its result, a worker's first import)
is measured against ``local`` with the same workers on the same study. Target: ≤ 1 s of
dask overhead per run. The map and planner caches are warmed first so no executor pays
for them. Usage: python bench/bench_executors.py [--n 2000]
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

from _common import ROOT  # noqa: F401  (puts the repo on sys.path)

from callosum.framework.progress import console  # noqa: E402
from callosum.framework.runner import run_study  # noqa: E402
from callosum.framework.study import parse_study  # noqa: E402

STUDY = """\
name = "bench-executors"
seed = 1999
executor = {executor}
[defaults]
body = {{ name = "two-arm-planar" }}
task = {{ name = "posture-to-posture" }}
planner = {{ name = "nf1" }}
evaluation = {{ n = {n}, record = 5 }}
[[runs]]
label = "nf1"
[sweep]
"seed" = [1, 2, 3, 4, 5, 6, 7, 8]
"""
EXECUTORS = {
    "local, 1 worker": '{ name = "local", workers = 1 }',
    "local, 2 workers": '{ name = "local", workers = 2 }',
    "dask, 2 workers": '{ name = "dask", workers = 2 }',
}


def timed_study(executor: str, n: int, folder: Path) -> float:
    """Wall seconds of the whole study, from an empty database to the last run recorded."""
    study = parse_study(STUDY.format(executor=executor, n=n), folder / "study.toml")
    console.quiet = True  # the per-run lines
    t0 = time.perf_counter()
    counts = run_study(study, f"sqlite:///{folder / 'results.db'}", folder / "runs")
    seconds = time.perf_counter() - t0
    console.quiet = False
    assert (counts["finished"], counts["failed"]) == (8, 0), counts
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="tasks planned per run")
    args = parser.parse_args()
    logging.getLogger("distributed").setLevel(logging.ERROR)
    with tempfile.TemporaryDirectory() as tmp:
        timed_study(EXECUTORS["local, 1 worker"], 50, Path(tmp))  # warm the map cache
    wall = {}
    for name, executor in EXECUTORS.items():
        with tempfile.TemporaryDirectory() as tmp:
            wall[name] = timed_study(executor, args.n, Path(tmp))
        print(f"{name}: {wall[name]:.1f} s for 8 runs of {args.n} nf1 plans")
    one, pool, dask = wall["local, 1 worker"], wall["local, 2 workers"], wall["dask, 2 workers"]
    overhead = (dask - pool) / 8
    print(
        f"local 2 workers vs 1 worker: {one / pool:.2f}x speed-up; dask 2 workers vs local 2 workers: "
        f"{dask / pool:.2f}x the time, {overhead:+.2f} s per run; target ≤ 1 s: {'PASS' if overhead <= 1 else 'FAIL'}"
    )


if __name__ == "__main__":
    main()

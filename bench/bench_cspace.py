"""Self-touch planning cost per configuration-space resolution and sensor density
(issue 14, requirement 6).

Why: §2 says the self-touch planner's failures "could be eliminated with more
configuration space maps"; finer maps and denser sensors cost memory (the
dissertation's planner needed 58 MB) and build time. For each sensor density (the
body's ``sensors_per_side``: 8 = 56 sensors, 16 = 112) and resolution (cells per joint)
this builds, in a fresh process with an empty map cache, the map and the self-touch
planning data (per-cell sensor mask words, cell index, one NF1 field per sensor), then
plans ``--n`` self-touching tasks with nf1, and prints: planning data (MB), the
process's peak resident memory above its start (MB; everything the build allocates,
transients included), build time, planning time per task, reached (and strictly
reached: the tip within half the sensor radius); each as a ratio to the first row (32
cells per joint and 56 sensors, the dissertation's), measured in the same run. Kernels
are compiled before the timed build (a plan at 8 cells per joint).

    .venv/bin/python bench/bench_cspace.py [--resolutions 32 48 64] [--per-side 8 16] [--n 500]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from _common import fresh_cache

DISSERTATION_MB = 58.0
DISSERTATION_REACHED = 0.9899


def rss_mb(field: str) -> float:
    """VmRSS (now) or VmHWM (peak) of this process, MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def one(resolution: int, per_side: int, n: int, seed: int) -> dict[str, float]:
    """Build and plan at one resolution and density (in this process; run it in a fresh one)."""
    import numpy as np

    from callosum.framework.drive.scoring import score
    from callosum.framework.plugins import registry
    from callosum.plugins.two_arm_planar.planners.touch_data import touch_data

    reg = registry()
    body = reg.get("body", "two-arm-planar").build({"sensors_per_side": per_side})
    task = reg.get("task", "self-touching").build(None, body)
    problems = task.sample(body, n, np.random.default_rng(seed))
    first = {k: v[:1] for k, v in problems.items()}
    with fresh_cache():
        reg.get("planner", "nf1").build({"resolution": 8}).plan(body, task, first)  # compile the kernels
        base = rss_mb("VmRSS")
        planner = reg.get("planner", "nf1").build({"resolution": resolution})
        t0 = time.perf_counter()
        planner.plan(body, task, first)  # builds the map and the touch data
        build_s = time.perf_counter() - t0
        peak = rss_mb("VmHWM") - base
        data = touch_data(body, resolution)  # from the cache just written
        t0 = time.perf_counter()
        traj = planner.plan(body, task, problems)
        plan_s = time.perf_counter() - t0
    scored = score(body, task, problems, traj)
    strict = score(body, task, problems, traj, strict=True).outcome == "reached"
    return {
        "resolution": resolution,
        "sensors": body.n_sensors,
        "data_mb": data.nbytes / 1e6,
        "map_mb": data.cmap.labels.nbytes / 1e6,
        "peak_mb": peak,
        "build_s": build_s,
        "plan_ms": 1000 * plan_s / n,
        "reached": float(np.mean(scored.outcome == "reached")),
        "reached_strict": float(np.mean(strict)),
    }


def main(resolutions: list[int], per_sides: list[int], n: int, seed: int) -> None:
    rows = []
    for m in per_sides:
        for r in resolutions:
            out = subprocess.run(
                [sys.executable, __file__, "--one", str(r), "--per-side", str(m), "--n", str(n), "--seed", str(seed)],
                capture_output=True,
                text=True,
            )
            if out.returncode:
                print(f"{r} cells per joint, {7 * m} sensors: failed: {out.stderr.strip().splitlines()[-1]}")
                continue
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)  # progress, and the raw numbers
    base = rows[0]
    print(
        f"self-touch nf1 planning, {n} tasks (seed {seed}); ratios against {base['resolution']} cells per "
        f"joint and {base['sensors']} sensors in this run; dissertation: {DISSERTATION_MB:g} MB, "
        f"{100 * DISSERTATION_REACHED:.2f} % reached"
    )
    for row in rows:
        ratio = lambda k: row[k] / base[k]  # noqa: E731
        print(
            f"{row['resolution']} cells per joint, {row['sensors']} sensors: planning data {row['data_mb']:.1f} MB "
            f"({ratio('data_mb'):.2f}x; "
            f"{row['data_mb'] / DISSERTATION_MB:.2f}x the 58 MB), map {row['map_mb']:.1f} MB, peak memory "
            f"+{row['peak_mb']:.0f} MB ({ratio('peak_mb'):.2f}x), build {row['build_s']:.1f} s "
            f"({ratio('build_s'):.2f}x), planning {row['plan_ms']:.2f} ms/task ({ratio('plan_ms'):.2f}x), "
            f"reached {100 * row['reached']:.2f} % (strictly {100 * row['reached_strict']:.2f} %)"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolutions", type=int, nargs="+", default=[32, 48, 64])
    parser.add_argument("--per-side", type=int, nargs="+", default=[8, 16], help="sensors per side (8 = 56)")
    parser.add_argument("--n", type=int, default=500)
    parser.add_argument("--seed", type=int, default=1999)
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(one(args.one, args.per_side[0], args.n, args.seed)))
    else:
        main(args.resolutions, args.per_side, args.n, args.seed)

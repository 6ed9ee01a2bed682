"""Teacher-dataset generation at the dissertation's sizes, and self-touch planning memory.

Why: every training run draws on these sets (45,000 p2p and 30,000 self-touching
trajectories, ~3 M and ~2 M samples); each must generate in ≤ 10 min on 2 cores, and
all self-touch planning data must fit the dissertation's 58 MB.
"""

from __future__ import annotations

import argparse

from _common import fresh_cache, timed
from callosum.framework.learn.datasets import teacher_dataset
from callosum.framework.plugins import registry
from callosum.plugins.two_arm_planar.planners.touch_data import touch_data

TARGET_S = 600.0
TARGET_MB = 58.0


def main(n_p2p: int, n_touch: int, seed: int) -> None:
    reg = registry()
    body = reg.get("body", "two-arm-planar").build()
    planner = reg.get("planner", "nf1").build()
    with fresh_cache():
        data, build_s = timed(lambda: touch_data(body, 32))
        full = 56 * data.cmap.labels.size  # 56 uncompressed 1-byte maps, the naive layout
        print(
            f"self-touch planning data: {data.nbytes / 1e6:.1f} MB (bits {data.bits.nbytes / 1e6:.1f}, "
            f"index {data.index.nbytes / 1e6:.1f}, fields {data.fields.nbytes / 1e6:.1f}); "
            f"56 full uint8 maps would be {full / 1e6:.1f} MB ({full / data.nbytes:.2f}x); "
            f"built in {build_s:.1f} s; target <= {TARGET_MB:g} MB: "
            f"{'PASS' if data.nbytes / 1e6 <= TARGET_MB else 'FAIL'}"
        )
        for name, n in (("posture-to-posture", n_p2p), ("self-touching", n_touch)):
            task = reg.get("task", name).build(None, body)
            ds, seconds = timed(lambda: teacher_dataset(body, task, planner, n, seed))
            mb = sum(a.nbytes for a in ds.arrays.values()) / 1e6
            _, load_s = timed(lambda: teacher_dataset(body, task, planner, n, seed))
            print(
                f"{name} teacher set: {n:,} trajectories, {len(ds):,} samples, {mb:.0f} MB, generated in "
                f"{seconds:.0f} s ({seconds / TARGET_S:.2f} of the {TARGET_S:.0f} s target: "
                f"{'PASS' if seconds <= TARGET_S else 'FAIL'}); cached memory-mapped load {load_s:.2f} s",
                flush=True,
            )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n-p2p", type=int, default=45_000)
    ap.add_argument("--n-touch", type=int, default=30_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    main(args.n_p2p, args.n_touch, args.seed)

"""Benchmark: the certified continuous collision check against the sampled one it replaced.

Why: scoring checks every step of every trajectory (DESIGN §7). The certified check
(conservative advancement, ``kernels.polyline_clearance``) must not miss a glancing
contact between samples, and should cost no more than 2× the old check, which sampled
each step every 0.25° and counted a collision only where a sample landed on one. Both run
here on the same straight-line p2p trajectories (10,000 random-but-hard tasks, η = 1°),
which also prints the colliding rate each gives (the sampled one at 0.25°, 0.05°, 0.01°).
Run: ``.venv/bin/python bench/bench_scoring.py``.
"""

from __future__ import annotations

import argparse
import math

import numba as nb
import numpy as np

from _common import median, setup, times
from callosum.plugins.two_arm_planar.planners.straight_line import StraightLineConfig, StraightLinePlanner
from callosum.plugins.two_arm_planar import kernels as K


@nb.njit(cache=True, parallel=True)
def sampled_check(traj, lengths, max_step, length, pairs):
    """The replaced check: clearance sampled every ≤ max_step degrees along each step."""
    n = traj.shape[0]
    min_c = np.empty(n)
    first_hit = np.full(n, -1, dtype=np.int64)
    for i in nb.prange(n):
        pts = np.empty((6, 2))
        best = K.posture_clearance(traj[i, 0, 0], traj[i, 0, 1], traj[i, 0, 2], traj[i, 0, 3], length, pairs, pts)
        if best <= K.CONTACT_EPS:
            first_hit[i] = 0
        for t in range(lengths[i] - 1):
            span = 0.0
            for k in range(4):
                span = max(span, abs(traj[i, t + 1, k] - traj[i, t, k]))
            steps = max(1, int(math.ceil(span / max_step - 1e-9)))
            for s in range(1, steps + 1):
                f = s / steps
                c = K.posture_clearance(
                    traj[i, t, 0] + f * (traj[i, t + 1, 0] - traj[i, t, 0]),
                    traj[i, t, 1] + f * (traj[i, t + 1, 1] - traj[i, t, 1]),
                    traj[i, t, 2] + f * (traj[i, t + 1, 2] - traj[i, t, 2]),
                    traj[i, t, 3] + f * (traj[i, t + 1, 3] - traj[i, t, 3]),
                    length,
                    pairs,
                    pts,
                )
                best = min(best, c)
                if c <= K.CONTACT_EPS and first_hit[i] < 0:
                    first_hit[i] = t + 1
        min_c[i] = best
    return min_c, first_hit


def main(n: int = 10_000, seed: int = 1999, repeats: int = 5) -> None:
    body, task, problems = setup(n, seed)
    traj = StraightLinePlanner(StraightLineConfig()).plan(body, task, problems)
    q = np.ascontiguousarray(traj.postures)
    lengths = traj.lengths
    certified = body.polyline_check(q, lengths)
    print(f"{n:,} straight-line p2p tasks (seed {seed}, {int(lengths.sum() - n):,} steps of ≤ 1°):")
    print(f"  certified: colliding {np.mean(certified[1] >= 0):.2%}, thick-arm contact {np.mean(certified[2]):.2%}")
    for step in (0.25, 0.05, 0.01):
        _, hit = sampled_check(q, lengths, step, body.length, K.PAIRS)
        missed = int(np.sum((certified[1] >= 0) & (hit < 0)))
        print(f"  sampled every {step}°: colliding {np.mean(hit >= 0):.2%} ({missed} collisions missed)")
    t_cert = median(times(lambda: body.polyline_check(q, lengths), repeats))
    t_samp = median(times(lambda: sampled_check(q, lengths, 0.25, body.length, K.PAIRS), repeats))
    ratio = t_cert / t_samp
    print(
        f"continuous check of {n:,} trajectories: certified {t_cert * 1000:.3g} ms vs sampled at 0.25° "
        f"{t_samp * 1000:.3g} ms: {ratio:.2f}x the sampled cost; target <= 2x: {'PASS' if ratio <= 2 else 'FAIL'}"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=1999)
    args = ap.parse_args()
    main(args.n, args.seed)

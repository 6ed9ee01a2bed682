"""Benchmark: configuration-space map build at 32 cells/joint, numba vs numpy; cached load.

Why: DESIGN §2 wants maps built vectorised and cached; the target is a build ≤ 0.1 s.
Run: ``.venv/bin/python bench/bench_map.py``.
"""

from __future__ import annotations

import argparse

import numpy as np

from _common import fmt, fresh_cache, median, setup, summary, timed, times
from callosum.framework.plan.cmaps import config_space_map
from callosum.plugins.two_arm_planar import reference


def main(resolution: int = 32, repeats: int = 5) -> None:
    """Print the build figures (numba median of ``repeats`` after a warm-up, numpy once)."""
    body, _, _ = setup()
    numba_s = median(times(lambda: body.grid_labels(resolution), repeats, warmup=1))
    numba_labels = body.grid_labels(resolution)
    numpy_labels, numpy_s = timed(
        lambda: reference.grid_labels(body.cell_centres(resolution), body.length, body.thickness)
    )
    same = bool(np.array_equal(numba_labels, numpy_labels))
    with fresh_cache() as d:
        _, first_s = timed(lambda: config_space_map(body, resolution, d))  # build + store
        load_s = median(times(lambda: config_space_map(body, resolution, d), repeats, warmup=0))
    print(
        f"resolution {resolution} ({resolution**4:,} cells); labels identical: {same}; "
        f"numba median of {repeats} after warm-up, numpy 1 run"
    )
    summary(f"map build ({resolution}^4)", numba_s, numpy_s, target=0.1)
    print(
        f"map cached load: {fmt(load_s)} (median of {repeats}, sha256-verified); first call build+store {fmt(first_s)}"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--resolution", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    main(a.resolution, a.repeats)

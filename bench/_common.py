"""Shared helpers for the bench/ scripts: timing, a throw-away map cache, standard setup.

Why: every benchmark must time the numba path against the numpy baseline of
``plugins/two_arm_planar/reference.py`` in the same run, with map caching controlled
(a fresh ``CALLOSUM_CACHE``) so a cache hit never hides build time.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterator

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # runnable as `python bench/x.py` without PYTHONPATH
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from callosum.plugins.tasks.posture_to_posture import PostureToPosture, PostureToPostureConfig  # noqa: E402
from callosum.plugins.two_arm_planar.body import TwoArmPlanar, TwoArmPlanarConfig  # noqa: E402


def times(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> list[float]:
    """Wall seconds of ``repeats`` calls after ``warmup`` untimed ones (compile, caches)."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    """(result, wall seconds) of one call: for baselines too slow to repeat."""
    t0 = time.perf_counter()
    result = fn()
    return result, time.perf_counter() - t0


def alternating(fns: list[Callable[[], Any]], repeats: int) -> list[tuple[Any, float]]:
    """Each fn's last result and its least wall seconds over ``repeats`` rounds, the fns
    called in turn each round: a before/after pair on a machine whose speed drifts."""
    out: list[tuple[Any, float]] = [(None, float("inf"))] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            result, seconds = timed(fn)
            out[i] = (result, min(out[i][1], seconds))
    return out


def median(xs: list[float]) -> float:
    return float(statistics.median(xs))


@contextlib.contextmanager
def fresh_cache() -> Iterator[Path]:
    """Point ``CALLOSUM_CACHE`` at an empty temporary directory for the block."""
    old = os.environ.get("CALLOSUM_CACHE")
    with tempfile.TemporaryDirectory(prefix="callosum-bench-") as d:
        os.environ["CALLOSUM_CACHE"] = d
        try:
            yield Path(d)
        finally:
            if old is None:
                os.environ.pop("CALLOSUM_CACHE", None)
            else:
                os.environ["CALLOSUM_CACHE"] = old


def setup(n_tasks: int = 0, seed: int = 0) -> tuple[TwoArmPlanar, PostureToPosture, dict[str, np.ndarray]]:
    """Default body and p2p task, plus ``n_tasks`` random-but-hard problems."""
    body = TwoArmPlanar(TwoArmPlanarConfig())
    task = PostureToPosture(PostureToPostureConfig(), body)
    problems = task.sample(body, n_tasks, np.random.default_rng(seed)) if n_tasks else {}
    return body, task, problems


def fmt(seconds: float, unit: str = "s") -> str:
    """Seconds rendered in ``unit`` ("s" or "ms") with 3 significant figures."""
    value = seconds * 1000 if unit == "ms" else seconds
    return f"{value:.3g} {unit}"


def summary(
    label: str, fast: float, slow: float, target: float | None = None, unit: str = "s", slow_note: str = "numpy"
) -> str:
    """One-line verdict, e.g. ``map build: 0.021 s (numba) vs 3.1 s (numpy): 148x faster;
    target <= 0.1 s: PASS``. ``fast`` / ``slow`` / ``target`` are in seconds."""
    line = f"{label}: {fmt(fast, unit)} (numba) vs {fmt(slow, unit)} ({slow_note}): {slow / fast:.0f}x faster"
    if target is not None:
        line += f"; target <= {fmt(target, unit)}: {'PASS' if fast <= target else 'FAIL'}"
    print(line, flush=True)
    return line


def free_map(body: TwoArmPlanar, resolution: int = 32) -> tuple[Any, np.ndarray]:
    """(ConfigSpaceMap, flat uint8 free mask) — built into the current cache, timed elsewhere."""
    from callosum.framework.plan.cmaps import config_space_map

    cmap = config_space_map(body, resolution)
    return cmap, np.ascontiguousarray(cmap.free.ravel().astype(np.uint8))


class Work:
    """The per-thread work arrays of the nf1 kernels (``NK.Work``, reused across calls via tags),
    allocated once so single-task timings measure planning, not 1 M-cell allocations."""

    def __init__(self, cells: int, max_steps: int = 2000) -> None:
        self.value = np.zeros(cells, dtype=np.int32)
        self.stamp = np.zeros(cells, dtype=np.int32)
        self.entry = np.zeros(cells, dtype=np.int32)
        self.queue = np.empty(cells, dtype=np.int64)
        self.path = np.empty(cells, dtype=np.int64)
        self.place = np.empty(cells, dtype=np.int32)
        self.out_q = np.full((max_steps + 1, 4), np.nan)
        self.out_p = np.full((max_steps + 1, 4), np.nan)
        self.last_tag = 0

    def tag(self) -> int:
        """A tag never used before on these arrays (marks "labelled in this call")."""
        self.last_tag += 1
        return self.last_tag

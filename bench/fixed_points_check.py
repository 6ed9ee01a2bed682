"""The fixed-points probe against an exhaustive float64 search, on a trained run.

Why: issue 36 — the probe once stored 13 "stable points" where there was one (copies
of one point that Adam's stop left 1e-4 … 1e-2 apart). This search shares nothing with
the probe but the inputs it holds the net at: per input it starts ``--forward`` states
iterated forward (``--iterate`` steps of h ← F(h): they fall onto stable points) and
``--newton`` states sent straight to damped Newton (which also finds saddles), polishes
every end state by Newton in float64 until ‖F(h) − h‖∞ < 1e-12, merges points within
1e-7 and classes them by the Jacobian's eigenvalues. It then compares, per input, the
probe's stored counts and points (``fixed_points.npz``) with what it found: the same
number of each class, and every point matched within 1e-8 both ways.

    python bench/fixed_points_check.py --study probes --label "visual target (Fig. 16)"

Its last line is ``AGREE k/k inputs`` or ``DISAGREE …`` (exit 1).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import torch

from callosum.framework.plugins import registry
from callosum.framework.probes import store
from callosum.framework.probes.run import ProbeJob, context
from callosum.framework.store import db, results
from callosum.framework.store.db import DEFAULT_ARTIFACTS, DEFAULT_URL
from callosum.framework.study import ComponentRef
from callosum.plugins.probes.fixed_points import held_inputs, matrices64

MATCH = 1e-8


def F(drive: np.ndarray, w: np.ndarray, h: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * (drive + h @ w.T)))


def polish(drive: np.ndarray, w: np.ndarray, h: np.ndarray, steps: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Newton (pseudo-inverse steps) with a backtracking line search on ‖F(h) − h‖², one
    start per row; rows stop once their residual is below 1e-13."""
    eye, h = np.eye(len(w)), h.copy()
    for _ in range(steps):
        r = F(drive, w, h) - h
        live = np.flatnonzero(np.abs(r).max(1) >= 1e-13)
        if not len(live):
            break
        f, rl, d = F(drive[live], w, h[live]), r[live], drive[live]
        step = -(np.linalg.pinv((f * (1 - f))[:, :, None] * w[None] - eye) @ rl[..., None])[..., 0]
        norm, t = (rl * rl).sum(1), np.ones(len(live))
        for _ in range(30):
            trial = h[live] + t[:, None] * step
            rt = F(d, w, trial) - trial
            worse = (rt * rt).sum(1) > norm
            if not worse.any():
                break
            t = np.where(worse, t / 2, t)
        h[live] = h[live] + t[:, None] * step
    return h, np.abs(F(drive, w, h) - h).max(1)


def exhaustive(drive: np.ndarray, w: np.ndarray, args: argparse.Namespace, rng: np.random.Generator) -> dict:
    n = len(w)
    d = np.broadcast_to(drive, (args.forward, n))
    h = rng.random((args.forward, n))
    for _ in range(args.iterate):
        h = F(d, w, h)
    starts = np.concatenate([h, rng.random((args.newton, n))])
    ends, res = polish(np.broadcast_to(drive, starts.shape), w, starts)
    ends = ends[res < 1e-12]
    unique: list[np.ndarray] = []
    for p in ends:
        if all(np.abs(p - u).max() > 1e-7 for u in unique):
            unique.append(p)
    pts = np.array(unique).reshape(-1, n)
    f = F(np.broadcast_to(drive, pts.shape), w, pts)
    eig = np.abs(np.linalg.eigvals((f * (1 - f))[:, :, None] * w[None]))
    cls = np.where(eig.max(1) < 1, 0, np.where(eig.min(1) > 1, 2, 1))
    return {"h": pts, "class": cls, "radius": eig.max(1)}


def matched(a: np.ndarray, b: np.ndarray) -> bool:
    if len(a) != len(b):
        return False
    return all(np.abs(b - p).max(1).min() < MATCH for p in a) and all(np.abs(a - p).max(1).min() < MATCH for p in b)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--study", default="probes")
    parser.add_argument("--label", default="visual target (Fig. 16)")
    parser.add_argument("--db", default=DEFAULT_URL)
    parser.add_argument("--artifacts", default=str(DEFAULT_ARTIFACTS))
    parser.add_argument("--forward", type=int, default=3000, help="forward-iterated starts per input")
    parser.add_argument("--iterate", type=int, default=1000, help="forward iterations per start")
    parser.add_argument("--newton", type=int, default=3000, help="damped-Newton starts per input")
    args = parser.parse_args()
    torch.set_num_threads(1)
    key = results.labelled(args.study, args.label, db=args.db)[0]
    spec = results.run_spec(key, db=args.db)
    engine = db.connect(args.db)
    done = store.probe_runs(engine, [key])
    done = done[(done["probe"] == "fixed-points") & (done["status"] == "finished")]
    if done.empty:
        sys.exit(f"run {key[:8]} has no finished fixed-points probe: run the study first")
    probe_key, params = done["probe_key"].iloc[-1], json.loads(done["config"].iloc[-1])
    ref = ComponentRef(name="fixed-points", params=params)
    path = next(p for name, p, _ in store.artifacts(engine, key, probe_key) if name == "fixed_points")
    with np.load(path) as z:
        stored = {k: z[k] for k in z.files}
    ctx = context(ProbeJob(spec, ref, results.artifact(key, "weights", db=args.db).parent, args.db))
    cfg = registry().get("probe", "fixed-points").config(**ref.params)
    m, rng = matrices64(ctx.model), np.random.default_rng(1999)
    agree, total = 0, 0
    print(f"run {key[:8]} {args.label}: probe {probe_key[:8]} against {args.forward} + {args.newton} starts per input")
    print(f"{'input':>10} {'problem':>7}  probe (stable/saddle/unstable)  exhaustive  points match")
    for name, (rowsel, x) in held_inputs(ctx, ctx.problems(cfg.problems), cfg.inputs).items():
        for i, xi in zip(rowsel, x):
            drive = m["b"] + xi.astype(np.float64) @ m["w_in"].T
            found = exhaustive(drive, m["w"], args, rng)
            mine = (stored["input"] == name) & (stored["problem"] == i)
            counts = [int((stored["class"][mine] == c).sum()) for c in range(3)]
            truth = [int((found["class"] == c).sum()) for c in range(3)]
            ok = counts == truth and matched(stored["h"][mine], found["h"])
            agree += ok
            total += 1
            print(f"{name:>10} {i:>7}  {counts!s:>30}  {truth!s:>10}  {'yes' if ok else 'NO'}")
    print(f"AGREE {agree}/{total} inputs" if agree == total else f"DISAGREE: {total - agree} of {total} inputs")
    sys.exit(0 if agree == total else 1)


if __name__ == "__main__":
    main()

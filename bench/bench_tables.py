"""Issue 31: a row's seeds trained as one ensemble against the same seeds trained one
after another, on a reduced Table 1 posture-to-posture row.

Why: Table 1 is 2 rows × 6 seeds of a tiny feedforward net, and minibatch steps are
72–81 % of a run (bench/README.md, "Where a table's time goes"); the ensemble
(framework/learn/ensemble.py) trains the 6 seeds as one batched model. Target: ≥ 4×
for 6 seeds, each seed's network the same as alone (float tolerance), a 6-seed ensemble
of the full row within 4 GB resident.

The row is the study's p2p run (its recipe: loss floor, goal samples, weight average,
batch size) on ``--trajectories`` teacher trajectories for ``--epochs`` epochs, without
its relabelling rounds (the ensemble has none yet). The teacher set is planned once into
a fresh cache; each way of training then runs in a fresh process of its own (one torch
thread, as the runner's workers), so that its peak RSS (``ru_maxrss``) is its own:
serial (``train_pairs`` per seed), the ensemble with the grouped-bmm kernel, the ensemble
with the vmap kernel. The weights are compared seed by seed against serial.

    .venv/bin/python bench/bench_tables.py                       # 6 seeds, 3,000 trajectories, 3 epochs
    .venv/bin/python bench/bench_tables.py --trajectories 1000 --epochs 2   # a quick look
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, fresh_cache

STUDIES = [ROOT / "studies" / "tables" / "table1.toml", ROOT / "studies" / "table1.toml"]
LABEL = "posture-to-posture"
TARGET = 4.0
PARTS = ("serial", "bmm", "vmap")


def row(seeds: int, trajectories: int, epochs: int):
    """The study's p2p specs of seeds 0 … seeds−1 and the reduced training config."""
    from callosum.framework.study import load_study

    study = load_study(next(p for p in STUDIES if p.exists()))
    specs = sorted((r for r in study.runs if r.label == LABEL), key=lambda r: r.seed)[:seeds]
    assert len(specs) == seeds and specs[0].training is not None, f"the study has {len(specs)} {LABEL} seeds"
    cfg = specs[0].training.model_copy(update={"trajectories": trajectories, "epochs": epochs, "relabel": None})
    return specs, cfg


def peak_mb() -> float:
    """This process's peak resident set since :func:`reset_peak` (VmHWM), else since it began."""
    try:
        status = Path("/proc/self/status").read_text()
        return next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmHWM:")) / 1024
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KB on Linux


def rss_mb() -> float:
    try:
        status = Path("/proc/self/status").read_text()
        return next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS:")) / 1024
    except (OSError, StopIteration):
        return float("nan")


def reset_peak() -> None:
    """Start the peak RSS afresh (Linux ≥ 4.0: writing 5 to clear_refs), so that the
    peak is training's, not the imports' or the teacher set's load."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def part(name: str, seeds: int, trajectories: int, epochs: int, out: Path) -> None:
    """One way of training, in this (fresh) process: prints a JSON line."""
    import torch

    from callosum.framework.learn.datasets import teacher_dataset
    from callosum.framework.learn.ensemble import train_pairs_ensemble
    from callosum.framework.learn.trained import build_network
    from callosum.framework.learn.training import train_pairs
    from callosum.framework.seeds import training_seed

    torch.set_num_threads(1)
    specs, cfg = row(seeds, trajectories, epochs)
    body, task, planner = (specs[0].component(k) for k in ("body", "task", "planner"))
    dataset = teacher_dataset(body, task, planner, cfg.trajectories, cfg.dataset_seed)
    models = [build_network(spec, body, task) for spec in specs]
    seeds_ = [training_seed(spec.seed) for spec in specs]
    # one-time costs of a process, paid before either way trains: torch.optim's first
    # optimizer imports torch._dynamo (~1.5 s), the goal samples' clearance kernel compiles
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])
    q = dataset.arrays["posture"][:2]
    body.segment_clear(q, q)
    before = rss_mb()
    reset_peak()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        if name == "serial":
            results = [train_pairs(m, dataset, cfg, Path(tmp) / f"{s}.pt", s) for m, s in zip(models, seeds_)]
        else:
            results = train_pairs_ensemble(models, dataset, cfg, seeds_, Path(tmp) / "e.pt", kernel=name)
    seconds = time.perf_counter() - t0
    torch.save([m.state_dict() for m in models], out / f"{name}.pt")
    steps = sum(r.epochs * -(-r.samples // cfg.batch_size) for r in results)
    print(
        json.dumps(
            {
                "seconds": seconds,
                "epoch_s": sum(r.seconds for r in results),
                "peak_mb": peak_mb(),
                "before_mb": before,
                "rows": len(dataset),
                "samples": results[0].samples,
                "steps": steps,
                "epochs": [r.epochs for r in results],
            }
        )
    )


def deviation(a: list[dict], b: list[dict]) -> tuple[float, float]:
    """Max |a − b| and max |a − b| / (|b| + 1e-3) over every seed's weights."""
    worst_abs = worst_rel = 0.0
    for x, y in zip(a, b):
        for k in x:
            d = (x[k] - y[k]).abs()
            worst_abs = max(worst_abs, float(d.max()))
            worst_rel = max(worst_rel, float((d / (y[k].abs() + 1e-3)).max()))
    return worst_abs, worst_rel


def main(seeds: int, trajectories: int, epochs: int, parts: list[str], repeats: int) -> None:
    import torch

    from callosum.framework.learn.datasets import teacher_dataset

    specs, cfg = row(seeds, trajectories, epochs)
    with fresh_cache(), tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        body, task, planner = (specs[0].component(k) for k in ("body", "task", "planner"))
        dataset = teacher_dataset(body, task, planner, cfg.trajectories, cfg.dataset_seed)
        print(
            f"teacher set: {trajectories:,} trajectories, {len(dataset):,} samples ({time.perf_counter() - t0:.1f} s)"
        )
        print(
            f"row: {LABEL} x {seeds} seeds, {epochs} epochs, batch {cfg.batch_size}, average {cfg.average}, "
            f"goal samples {cfg.goal_samples} (no relabel rounds); one torch thread, a fresh process each"
            + (f", best of {repeats} alternating runs" if repeats > 1 else "")
        )
        done: dict[str, dict] = {}
        for _ in range(repeats):
            for name in parts:
                args = [
                    sys.executable,
                    __file__,
                    "--part",
                    name,
                    "--out",
                    tmp,
                    "--seeds",
                    str(seeds),
                    "--trajectories",
                    str(trajectories),
                    "--epochs",
                    str(epochs),
                ]
                run = subprocess.run(args, capture_output=True, text=True, env=os.environ.copy(), check=False)
                if run.returncode:
                    raise SystemExit(f"{name} failed:\n{run.stderr[-3000:]}")
                got = json.loads(run.stdout.strip().splitlines()[-1])
                if name not in done or got["seconds"] < done[name]["seconds"]:
                    done[name] = got
        print("   (s)     all in   epochs    setup   ms/step   steps/seed   peak RSS training   RSS before")
        for name, d in done.items():
            per_seed = d["steps"] // seeds  # minibatch steps of one seed
            step_ms = 1e3 * d["epoch_s"] / (d["steps"] if name == "serial" else per_seed)
            print(
                f"  {name:>7} {d['seconds']:8.2f} {d['epoch_s']:8.2f} {d['seconds'] - d['epoch_s']:8.2f} {step_ms:9.2f}"
                f" {per_seed:12,} {d['peak_mb']:15.0f} MB {d['before_mb']:9.0f} MB"
            )
        print(
            f"  (ms/step: one seed's step for serial, a step of all {seeds} seeds for an ensemble; setup: pairs, goal "
            "samples, splits, optimizer; epochs per seed: "
            + ", ".join(f"{n} {d['epochs']}" for n, d in done.items())
            + ")"
        )
        weights = {name: torch.load(Path(tmp) / f"{name}.pt") for name in done}
    if "serial" not in done:
        return
    serial = done["serial"]
    scale_rows, scale_epochs = 45_000 / trajectories, 45 / epochs  # the full row: 45,000 trajectories, 45 epochs
    for name, d in done.items():
        if name == "serial":
            continue
        worst_abs, worst_rel = deviation(weights[name], weights["serial"])
        print(
            f"  {name} vs serial: {serial['seconds'] / d['seconds']:.2f}x all in, {serial['epoch_s'] / d['epoch_s']:.2f}x "
            f"in the epochs; weights max |diff| {worst_abs:.2g} (relative {worst_rel:.2g})"
        )
    fast = min((n for n in done if n != "serial"), key=lambda n: done[n]["epoch_s"], default=None)
    if fast is None:
        return

    def projected(d: dict) -> float:  # setup grows with the rows, epochs with rows and epochs
        return (d["seconds"] - d["epoch_s"]) * scale_rows + d["epoch_s"] * scale_rows * scale_epochs

    print(
        f"projected, the full row's teacher-data training ({seeds} seeds, 45,000 trajectories, 45 epochs, "
        f"no relabel rounds): serial {projected(serial) / 60:.0f} min, ensemble ({fast}) "
        f"{projected(done[fast]) / 60:.1f} min: {projected(serial) / projected(done[fast]):.1f}x"
    )
    d = done[fast]
    ratio = serial["epoch_s"] / d["epoch_s"]
    print(
        f"row ensemble ({seeds} seeds, {fast}): epochs {d['epoch_s']:.3g} s vs {serial['epoch_s']:.3g} s (serial): "
        f"{ratio:.1f}x faster ({serial['seconds'] / d['seconds']:.1f}x all in); peak RSS training {d['peak_mb']:.0f} MB "
        f"vs {serial['peak_mb']:.0f} MB; target >= {TARGET:.0f}x: {'PASS' if ratio >= TARGET else 'FAIL'}",
        flush=True,
    )


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=6)
    p.add_argument("--trajectories", type=int, default=3000)
    p.add_argument("--epochs", type=int, default=3)
    p.add_argument("--parts", default=",".join(PARTS), help="comma-separated: serial, bmm, vmap")
    p.add_argument(
        "--repeats", type=int, default=1, help="run each part this many times, alternating; keep the fastest"
    )
    p.add_argument("--part", choices=PARTS, help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.part:
        part(a.part, a.seeds, a.trajectories, a.epochs, a.out)
    else:
        main(a.seeds, a.trajectories, a.epochs, a.parts.split(","), a.repeats)

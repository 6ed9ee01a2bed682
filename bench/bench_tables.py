"""Issue 31: a row's seeds trained as one ensemble against the same seeds trained one
after another, on a reduced Table 1 posture-to-posture row.

Why: Table 1 is 2 rows × 6 seeds of a tiny feedforward net, and minibatch steps are
72–81 % of a run (bench/README.md, "Where a table's time goes"); the ensemble
(framework/learn/ensemble.py) trains the 6 seeds as one batched model. Target: ≥ 4×
for 6 seeds, each seed's network the same as alone (float tolerance), a 6-seed ensemble
of the full row within 4 GB resident.

The row is the study's p2p run (its recipe: loss floor, goal samples, weight average,
batch size) on ``--trajectories`` teacher trajectories for ``--epochs`` epochs, without
its relabelling rounds (``--relabel N``: with them, on N tasks a round, one epoch each).
The teacher set is planned once into
a fresh cache; each way of training then runs in a fresh process of its own (one torch
thread, as the runner's workers), so that its peak RSS (``ru_maxrss``) is its own:
serial (``train_pairs`` per seed), the ensemble with the grouped-bmm kernel, the ensemble
with the vmap kernel. The weights are compared seed by seed against serial.

    .venv/bin/python bench/bench_tables.py                       # 6 seeds, 3,000 trajectories, 3 epochs
    .venv/bin/python bench/bench_tables.py --trajectories 1000 --epochs 2   # a quick look
    .venv/bin/python bench/bench_tables.py --parts serial,bmm --relabel 2000    # with the recipe's 4 relabel rounds

``--row fig16``: the same comparison for a row of recurrent networks trained through
time, the Table 2 Fig. 16 row (``studies/tables/table2.toml``: fully segregated,
visual targets, its recipe: nf1-clear's still-idle teacher, idle weight 4, minibatches of
32, lr decay 0.982), seeds 0 … ``--seeds``−1 (3 by default; seeds past the study's are
the same run with another seed): serial (``train_sequences`` per seed) against the
ensemble (``framework/learn/ensemble_sequences.py``, the grouped BPTT kernel), projected
to the full row's 30,000 trajectories and 200 epochs.

    .venv/bin/python bench/bench_tables.py --row fig16            # 3 seeds, 3,000 trajectories, 3 epochs
"""

from __future__ import annotations

import argparse
import json
import math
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
RECURRENT_STUDIES = [ROOT / "studies" / "tables" / "table2.toml", ROOT / "studies" / "table2.toml"]
FIG16 = "visual target (Fig. 16)"
RECURRENT_PARTS = ("serial", "ensemble")
FULL_FIG16 = (30_000, 200)  # the row's trajectories and epochs


def row(seeds: int, trajectories: int, epochs: int, relabel: int = 0):
    """The study's p2p specs of seeds 0 … seeds−1 and the reduced training config
    (``relabel``: its relabelling rounds on this many tasks each, of one epoch; 0: none)."""
    from callosum.framework.study import load_study

    study = load_study(next(p for p in STUDIES if p.exists()))
    specs = sorted((r for r in study.runs if r.label == LABEL), key=lambda r: r.seed)[:seeds]
    assert len(specs) == seeds and specs[0].training is not None, f"the study has {len(specs)} {LABEL} seeds"
    rounds = specs[0].training.relabel
    if relabel and rounds is None:
        raise SystemExit(f"the study's {LABEL} row has no relabelling rounds")
    rounds = rounds.model_copy(update={"problems": relabel, "epochs": 1}) if relabel and rounds else None
    cfg = specs[0].training.model_copy(update={"trajectories": trajectories, "epochs": epochs, "relabel": rounds})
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


def say_part(seconds: float, results: list, rows: int, steps: int, before: float) -> None:
    """A part's JSON line: its times, peak memory and sizes (what run_parts reads)."""
    summary = {"seconds": seconds, "epoch_s": sum(r.seconds for r in results), "peak_mb": peak_mb()}
    summary |= {"before_mb": before, "rows": rows, "samples": results[0].samples, "steps": steps}
    print(json.dumps(summary | {"epochs": [r.epochs for r in results]}))


def part(name: str, seeds: int, trajectories: int, epochs: int, out: Path, relabel: int = 0) -> None:
    """One way of training, in this (fresh) process: prints a JSON line."""
    import torch

    from callosum.framework.learn.datasets import teacher_dataset
    from callosum.framework.learn.ensemble import train_pairs_ensemble
    from callosum.framework.learn.trained import build_network
    from callosum.framework.learn.training import train_pairs
    from callosum.framework.seeds import training_seed

    torch.set_num_threads(1)
    specs, cfg = row(seeds, trajectories, epochs, relabel)
    body, task, planner = (specs[0].component(k) for k in ("body", "task", "planner"))
    dataset = teacher_dataset(body, task, planner, cfg.trajectories, cfg.dataset_seed)
    teacher = {"planner": planner, "rollout": specs[0].rollout}  # the relabelling rounds' (if any)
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
            results = [
                train_pairs(m, dataset, cfg, Path(tmp) / f"{s}.pt", s, **teacher) for m, s in zip(models, seeds_)
            ]
        else:
            results = train_pairs_ensemble(models, dataset, cfg, seeds_, Path(tmp) / "e.pt", kernel=name, **teacher)
    seconds = time.perf_counter() - t0
    torch.save([m.state_dict() for m in models], out / f"{name}.pt")
    steps = sum(r.epochs * -(-r.samples // cfg.batch_size) for r in results)
    say_part(seconds, results, len(dataset), steps, before)


def recurrent_row(seeds: int, trajectories: int, epochs: int):
    """The Fig. 16 spec of seeds 0 … seeds−1 with the reduced training config, and that config."""
    from callosum.framework.study import load_study

    study = load_study(next(p for p in RECURRENT_STUDIES if p.exists()))
    spec = next(r for r in study.runs if r.label == FIG16 and r.seed == 0)
    assert spec.training is not None
    cfg = spec.training.model_copy(update={"trajectories": trajectories, "epochs": epochs})
    base = spec.model_copy(update={"training": cfg})
    return [base.model_copy(update={"seed": s}) for s in range(seeds)], cfg


def minibatches(n_units: int, cfg) -> int:
    """Minibatches of one epoch of a sequence training on ``n_units`` trajectories (its
    validation share held out), as ``TeacherSequences.batches`` groups them."""
    from callosum.framework.learn.sequences import POOL

    n = n_units - max(1, math.ceil(cfg.validation * n_units))
    full, rest = divmod(n, cfg.sequence.batch * POOL)
    return full * POOL + math.ceil(rest / cfg.sequence.batch)


def recurrent_part(name: str, seeds: int, trajectories: int, epochs: int, out: Path) -> None:
    """One way of training the recurrent row, in this (fresh) process: prints a JSON line."""
    import torch

    from callosum.framework.learn.ensemble_sequences import train_sequences_ensemble
    from callosum.framework.learn.sequences import train_sequences
    from callosum.framework.learn.trained import build_network, training_dataset
    from callosum.framework.seeds import training_seed

    torch.set_num_threads(1)
    specs, cfg = recurrent_row(seeds, trajectories, epochs)
    body, task, planner = (specs[0].component(k) for k in ("body", "task", "planner"))
    dataset = training_dataset(specs[0], body, task, planner)
    models = [build_network(spec, body, task) for spec in specs]
    seeds_ = [training_seed(spec.seed) for spec in specs]
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])  # torch.optim's one-time import, paid before either
    before = rss_mb()
    reset_peak()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        if name == "serial":
            results = [train_sequences(m, dataset, cfg, Path(tmp) / f"{s}.pt", s) for m, s in zip(models, seeds_)]
        else:
            results = train_sequences_ensemble(models, dataset, cfg, seeds_, Path(tmp) / "e.pt")
    seconds = time.perf_counter() - t0
    torch.save([m.state_dict() for m in models], out / f"{name}.pt")
    steps = sum(r.epochs for r in results) * minibatches(dataset.n_trajectories, cfg)
    say_part(seconds, results, len(dataset), steps, before)


def deviation(a: list[dict], b: list[dict]) -> tuple[float, float]:
    """Max |a − b| and max |a − b| / (|b| + 1e-3) over every seed's weights."""
    worst_abs = worst_rel = 0.0
    for x, y in zip(a, b):
        for k in x:
            d = (x[k] - y[k]).abs()
            worst_abs = max(worst_abs, float(d.max()))
            worst_rel = max(worst_rel, float((d / (y[k].abs() + 1e-3)).max()))
    return worst_abs, worst_rel


def run_parts(
    parts: list[str], repeats: int, tmp: str, seeds: int, trajectories: int, epochs: int, extra: list[str]
) -> dict[str, dict]:
    """Each part in a fresh process of its own (``repeats`` times, alternating): the fastest run of each."""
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
                *extra,
            ]
            run = subprocess.run(args, capture_output=True, text=True, env=os.environ.copy(), check=False)
            if run.returncode:
                raise SystemExit(f"{name} failed:\n{run.stderr[-3000:]}")
            got = json.loads(run.stdout.strip().splitlines()[-1])
            if name not in done or got["seconds"] < done[name]["seconds"]:
                done[name] = got
    return done


def step_ms(name: str, d: dict, seeds: int) -> float:
    """Milliseconds a minibatch step: one seed's for serial, all seeds' for an ensemble."""
    return 1e3 * d["epoch_s"] / (d["steps"] if name == "serial" else d["steps"] // seeds)


def print_table(done: dict[str, dict], seeds: int, setup: str) -> None:
    print("   (s)     all in   epochs    setup   ms/step   steps/seed   peak RSS training   RSS before")
    for name, d in done.items():
        per_seed = d["steps"] // seeds  # minibatch steps of one seed
        print(
            f"  {name:>7} {d['seconds']:8.2f} {d['epoch_s']:8.2f} {d['seconds'] - d['epoch_s']:8.2f}"
            f" {step_ms(name, d, seeds):9.2f}"
            f" {per_seed:12,} {d['peak_mb']:15.0f} MB {d['before_mb']:9.0f} MB"
        )
    print(
        f"  (ms/step: one seed's step for serial, a step of all {seeds} seeds for an ensemble; setup: {setup}; "
        "epochs per seed: " + ", ".join(f"{n} {d['epochs']}" for n, d in done.items()) + ")"
    )


def recurrent_teacher(specs: list) -> tuple[int, float]:
    """The row's teacher set planned into the (fresh) cache: its samples and seconds."""
    from callosum.framework.learn.trained import training_dataset

    t0 = time.perf_counter()
    body, task, planner = (specs[0].component(k) for k in ("body", "task", "planner"))
    dataset = training_dataset(specs[0], body, task, planner)
    return len(dataset), time.perf_counter() - t0


def speed_index(repeats: int = 3) -> tuple[float, float]:
    """This machine's speed now, the yardstick of whole-table walls measured on different
    days (bench/time_study.py): seconds planning the Fig. 16 row's 3,000 teacher
    trajectories and ms a step of its 3-seed ensemble (best of ``repeats``), exactly
    ``--row fig16 --parts ensemble --repeats 3``'s figures. A few trajectories are planned
    first, untimed: the planner's numba kernels are compiled on their first use on a
    machine (~45 s, then loaded from numba's disk cache), which is not the machine's speed."""
    specs, _ = recurrent_row(3, 3000, 3)
    with fresh_cache():
        recurrent_teacher(recurrent_row(3, 20, 3)[0])
    with fresh_cache(), tempfile.TemporaryDirectory() as tmp:
        _, teacher_s = recurrent_teacher(specs)
        done = run_parts(["ensemble"], repeats, tmp, 3, 3000, 3, ["--row", "fig16"])
    return teacher_s, step_ms("ensemble", done["ensemble"], 3)


def recurrent_main(seeds: int, trajectories: int, epochs: int, parts: list[str], repeats: int) -> None:
    """The Fig. 16 row, serial against the ensemble (see the module docstring)."""
    import torch

    specs, cfg = recurrent_row(seeds, trajectories, epochs)
    assert cfg.sequence is not None
    with fresh_cache(), tempfile.TemporaryDirectory() as tmp:
        samples, teacher_s = recurrent_teacher(specs)
        print(f"teacher set: {trajectories:,} trajectories, {samples:,} samples ({teacher_s:.1f} s)")
        print(
            f"row: {FIG16} x {seeds} seeds, {epochs} epochs, minibatches of {cfg.sequence.batch}, lr decay "
            f"{cfg.lr_decay}, idle weight {cfg.sequence.idle_weight}, still-idle teacher; one torch thread, a fresh "
            "process each" + (f", best of {repeats} alternating runs" if repeats > 1 else "")
        )
        done = run_parts(parts, repeats, tmp, seeds, trajectories, epochs, ["--row", "fig16"])
        print_table(done, seeds, "the teacher view and its segment store, splits, optimizer")
        weights = {name: torch.load(Path(tmp) / f"{name}.pt") for name in done}
    if "serial" not in done or "ensemble" not in done:
        return
    serial, d = done["serial"], done["ensemble"]
    worst_abs, worst_rel = deviation(weights["ensemble"], weights["serial"])
    print(
        f"  ensemble vs serial: {serial['seconds'] / d['seconds']:.2f}x all in, {serial['epoch_s'] / d['epoch_s']:.2f}x "
        f"in the epochs; weights max |diff| {worst_abs:.2g} (relative {worst_rel:.2g})"
    )
    rows, full_epochs = FULL_FIG16
    scale_rows, scale_epochs = rows / trajectories, full_epochs / epochs

    def projected(d: dict) -> float:  # setup grows with the rows, epochs with rows and epochs
        return (d["seconds"] - d["epoch_s"]) * scale_rows + d["epoch_s"] * scale_rows * scale_epochs

    print(
        f"projected, the full row's training ({seeds} seeds, {rows:,} trajectories, {full_epochs} epochs): serial "
        f"{projected(serial) / 60:.0f} min, ensemble {projected(d) / 60:.1f} min: {projected(serial) / projected(d):.1f}x"
    )
    print(
        f"row ensemble ({seeds} seeds, bptt): epochs {d['epoch_s']:.3g} s vs {serial['epoch_s']:.3g} s (serial): "
        f"{serial['epoch_s'] / d['epoch_s']:.1f}x faster ({serial['seconds'] / d['seconds']:.1f}x all in); peak RSS "
        f"training {d['peak_mb']:.0f} MB vs {serial['peak_mb']:.0f} MB; weights {'equal' if worst_abs == 0 else 'differ'}",
        flush=True,
    )


def main(seeds: int, trajectories: int, epochs: int, parts: list[str], repeats: int, relabel: int = 0) -> None:
    import torch

    from callosum.framework.learn.datasets import teacher_dataset

    specs, cfg = row(seeds, trajectories, epochs, relabel)
    rounds = "no relabel rounds" if cfg.relabel is None else f"{cfg.relabel.rounds} relabel rounds of {relabel:,} tasks"
    with fresh_cache(), tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        body, task, planner = (specs[0].component(k) for k in ("body", "task", "planner"))
        dataset = teacher_dataset(body, task, planner, cfg.trajectories, cfg.dataset_seed)
        print(
            f"teacher set: {trajectories:,} trajectories, {len(dataset):,} samples ({time.perf_counter() - t0:.1f} s)"
        )
        print(
            f"row: {LABEL} x {seeds} seeds, {epochs} epochs, batch {cfg.batch_size}, average {cfg.average}, "
            f"goal samples {cfg.goal_samples} ({rounds}); one torch thread, a fresh process each"
            + (f", best of {repeats} alternating runs" if repeats > 1 else "")
        )
        done = run_parts(parts, repeats, tmp, seeds, trajectories, epochs, ["--relabel", str(relabel)])
        print_table(done, seeds, "pairs, goal samples, splits, optimizer" + (", relabel rounds" if relabel else ""))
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
            + ("; with relabel rounds not float-close (docs/decisions/training.md)" if relabel else "")
        )
    fast = min((n for n in done if n != "serial"), key=lambda n: done[n]["epoch_s"], default=None)
    if fast is None:
        return

    def projected(d: dict) -> float:  # setup grows with the rows, epochs with rows and epochs
        return (d["seconds"] - d["epoch_s"]) * scale_rows + d["epoch_s"] * scale_rows * scale_epochs

    print(
        f"projected, the full row's teacher-data training ({seeds} seeds, 45,000 trajectories, 45 epochs, "
        f"relabel rounds apart): serial {projected(serial) / 60:.0f} min, ensemble ({fast}) "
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
    p.add_argument("--row", choices=("p2p", "fig16"), default="p2p", help="Table 1 p2p (default) or Table 2 Fig. 16")
    p.add_argument("--seeds", type=int, help="6 for p2p, 3 for fig16")
    p.add_argument("--trajectories", type=int, default=3000)
    p.add_argument("--epochs", type=int, default=3)
    p.add_argument("--parts", help="comma-separated: serial, bmm, vmap (p2p) or serial, ensemble (fig16)")
    p.add_argument(
        "--repeats", type=int, default=1, help="run each part this many times, alternating; keep the fastest"
    )
    p.add_argument("--relabel", type=int, default=0, help="p2p: the recipe's relabel rounds on this many tasks each")
    p.add_argument("--speed-index", action="store_true", help="print speed_index()'s two figures as JSON")
    p.add_argument("--part", choices=PARTS + RECURRENT_PARTS[1:], help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    a = p.parse_args()
    recurrent = a.row == "fig16"
    n_seeds = a.seeds if a.seeds is not None else (3 if recurrent else 6)
    if a.speed_index:
        print(json.dumps(speed_index()))
    elif a.part:
        if recurrent:
            recurrent_part(a.part, n_seeds, a.trajectories, a.epochs, a.out)
        else:
            part(a.part, n_seeds, a.trajectories, a.epochs, a.out, a.relabel)
    else:
        parts = (a.parts or ",".join(RECURRENT_PARTS if recurrent else PARTS)).split(",")
        if recurrent:
            recurrent_main(n_seeds, a.trajectories, a.epochs, parts, a.repeats)
        else:
            main(n_seeds, a.trajectories, a.epochs, parts, a.repeats, a.relabel)

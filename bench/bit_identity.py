"""Does a refactoring change any number? Run the planner study and a small network study
(bench/bit_identity.toml) into a fresh database and cache, then compare two such runs:
every metric (timings and the weights file's size excepted) by run label, and every trained network's weight tensors.

    git checkout OLD && .venv/bin/python bench/bit_identity.py run /tmp/old
    git checkout NEW && .venv/bin/python bench/bit_identity.py run /tmp/new
    .venv/bin/python bench/bit_identity.py compare /tmp/old /tmp/new

Runs are matched by label and seed, not key: run keys hash the components' code ids,
which any source edit changes (issue 13), while the numbers must not change.

``databases A.db B.db [--study NAME]`` compares the metrics alone of two results
databases, e.g. a whole table run before and after a change (issue 31):

    .venv/bin/python bench/bit_identity.py databases /tmp/before/table1.db /tmp/after/table1.db
    .venv/bin/python bench/bit_identity.py databases table2.db fig13.db --study table2 --other-study table2_fig13

``plans FILE [--n N]`` plans N tasks (default 3,000) of each task of the two tables' studies
with each planner they name, in this process, and saves every trajectory (postures,
targets, lengths) to FILE (.npz); ``compare-plans A B`` compares two such files array by
array: a planner change before and after, whose every run key changes (issue 31):

    git checkout OLD && .venv/bin/python bench/bit_identity.py plans /tmp/old.npz
    git checkout NEW && .venv/bin/python bench/bit_identity.py plans /tmp/new.npz
    .venv/bin/python bench/bit_identity.py compare-plans /tmp/old.npz /tmp/new.npz
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDIES = (ROOT / "studies" / "tables" / "planner.toml", ROOT / "bench" / "bit_identity.toml")
TABLES = (ROOT / "studies" / "tables" / "table1.toml", ROOT / "studies" / "tables" / "table2.toml")
TIMINGS = ("_s", "_per_s", "_ms_per_task", "seconds")
NOT_NUMBERS = ("weights_bytes",)  # the weights file's size: it also stores the resolved config as metadata


def run(folder: Path) -> None:
    """Both studies into ``folder`` (results.db, cache/, runs/), from scratch."""
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    env = os.environ | {"CALLOSUM_CACHE": str(folder / "cache")}
    callosum = Path(sys.executable).with_name("callosum")
    for study in STUDIES:
        args = [
            str(callosum),
            "run",
            str(study),
            "--db",
            f"sqlite:///{folder / 'results.db'}",
            "--artifacts",
            str(folder / "runs"),
        ]
        subprocess.run(args, cwd=ROOT, env=env, check=True)


def metric_rows(db_path: Path, study: str | None = None) -> list[tuple]:
    """(study, label, seed, key, metric, step, value) of every metric in a results database."""
    if not db_path.is_file():
        raise SystemExit(f"{db_path}: no such results database")
    query = (
        "select s.name, r.label, r.seed, r.key, m.name, m.step, m.value from metrics m"
        " join runs r on r.id = m.run_id join studies s on s.id = r.study_id"
    )
    with sqlite3.connect(db_path) as db:
        rows = db.execute(query + (" where s.name = ?" if study else ""), (study,) if study else ()).fetchall()
    return rows


def metric_fingerprint(rows: list[tuple], with_study: bool = True) -> dict[str, str]:
    """Study/label/seed/metric/step → repr(value), timings and the weights file's size left out."""
    return {
        (f"{study}/" if with_study else "") + f"{label}/seed {seed}/{name}/{step}": repr(value)
        for study, label, seed, _, name, step, value in rows
        if not name.endswith(TIMINGS + NOT_NUMBERS)
    }


def fingerprint(folder: Path) -> dict[str, str]:
    """The metrics' fingerprint, and label/weights → sha256 of the weight tensors."""
    import torch

    rows = metric_rows(folder / "results.db")
    out = metric_fingerprint(rows)
    labels = {key: f"{label}/seed {seed}" for _, label, seed, key, *_ in rows}
    for weights in sorted((folder / "runs").rglob("weights.pt")):
        state = torch.load(weights, map_location="cpu", weights_only=True)["state"]
        digest = hashlib.sha256()
        for name in sorted(state):
            digest.update(name.encode() + state[name].contiguous().numpy().tobytes())
        out[f"{labels.get(weights.parent.name, weights.parent.name)}/weights"] = digest.hexdigest()
    return out


def compare(a: Path, b: Path) -> int:
    return verdict(fingerprint(a), fingerprint(b))


def compare_databases(a: Path, b: Path, study: str | None, other: str | None = None) -> int:
    """``study``: that study's metrics alone (``other``: the second database's study of
    that name instead, e.g. one row of a table run as a study of its own, compared with
    the same runs of the first)."""
    rows_b = metric_rows(b, other or study)
    if other is not None:  # the second study's runs, matched by label and seed in the first
        runs = {(label, seed) for _, label, seed, *_ in rows_b}
        rows_a = [row for row in metric_rows(a, study) if (row[1], row[2]) in runs]
        return verdict(metric_fingerprint(rows_a, False), metric_fingerprint(rows_b, False))
    return verdict(metric_fingerprint(metric_rows(a, study)), metric_fingerprint(rows_b))


def plans(path: Path, n: int) -> None:
    """Each (task, planner) pair of the tables' runs, the first run of each pair's
    configs, on ``n`` tasks drawn with seed 0: every trajectory into ``path``."""
    import numpy as np

    from callosum.framework.study import load_study

    saved: dict[str, np.ndarray] = {}
    for study in TABLES:
        for spec in load_study(study).runs:
            if spec.planner is None:
                continue
            body, task, planner = (spec.component(k) for k in ("body", "task", "planner"))
            name = f"{type(task).__name__}-{type(planner).__name__}"
            if f"{name}.lengths" in saved:
                continue
            plan = planner.plan(body, task, task.sample(body, n, np.random.default_rng(0)))
            saved |= {f"{name}.postures": plan.postures, f"{name}.lengths": plan.lengths}
            if plan.targets is not None:
                saved[f"{name}.targets"] = plan.targets
            print(f"{name}: {n} plans, {plan.lengths.mean():.1f} postures on average", flush=True)
    np.savez(path, **saved)


def compare_plans(a: Path, b: Path) -> int:
    import numpy as np

    with np.load(a) as fa, np.load(b) as fb:
        names = sorted(set(fa.files) | set(fb.files))
        differ = [
            k
            for k in names
            if k not in fa.files or k not in fb.files or not np.array_equal(fa[k], fb[k], equal_nan=True)
        ]
    for name in differ[:20]:
        print(f"differs: {name}")
    print(f"plans: {len(names)} arrays compared: {'IDENTICAL' if not differ else f'{len(differ)} DIFFER'}")
    return 1 if differ else 0


def verdict(fa: dict[str, str], fb: dict[str, str]) -> int:
    differ = sorted(k for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k))
    for key in differ[:20]:
        print(f"differs: {key}: {fa.get(key)} vs {fb.get(key)}")
    metrics = sum(not k.endswith("/weights") for k in fa)
    networks = sum(k.endswith("/weights") for k in fa)
    said = "IDENTICAL" if not differ else f"{len(differ)} DIFFER"
    print(f"bit identity: {metrics} metrics and {networks} networks' weights compared: {said}")
    return 1 if differ else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("run").add_argument("folder", type=Path)
    both = sub.add_parser("compare")
    both.add_argument("a", type=Path)
    both.add_argument("b", type=Path)
    dbs = sub.add_parser("databases")
    dbs.add_argument("a", type=Path)
    dbs.add_argument("b", type=Path)
    dbs.add_argument("--study", help="this study's metrics alone")
    dbs.add_argument("--other-study", help="the second database's study (with --study): runs matched by label and seed")
    planned = sub.add_parser("plans")
    planned.add_argument("file", type=Path)
    planned.add_argument("--n", type=int, default=3000, help="tasks of each task")
    compared = sub.add_parser("compare-plans")
    compared.add_argument("a", type=Path)
    compared.add_argument("b", type=Path)
    args = parser.parse_args()
    if args.command == "run":
        run(args.folder)
        return 0
    if args.command == "plans":
        plans(args.file, args.n)
        return 0
    if args.command == "compare-plans":
        return compare_plans(args.a, args.b)
    if args.command == "databases":
        if args.other_study and not args.study:
            parser.error("--other-study needs --study")
        return compare_databases(args.a, args.b, args.study, args.other_study)
    return compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())

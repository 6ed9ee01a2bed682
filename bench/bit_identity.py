"""Does a refactoring change any number? Run the planner study and a small network study
(bench/bit_identity.toml) into a fresh database and cache, then compare two such runs:
every metric (timings and the weights file's size excepted) by run label, and every trained network's weight tensors.

    git checkout OLD && .venv/bin/python bench/bit_identity.py run /tmp/old
    git checkout NEW && .venv/bin/python bench/bit_identity.py run /tmp/new
    .venv/bin/python bench/bit_identity.py compare /tmp/old /tmp/new

Runs are matched by label, not key: run keys hash the components' code ids, which any
source edit changes (issue 13), while the numbers must not change.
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


def fingerprint(folder: Path) -> dict[str, str]:
    """Label/metric/step → repr(value), and label/weights → sha256 of the weight tensors."""
    import torch

    with sqlite3.connect(folder / "results.db") as db:
        rows = db.execute(
            "select r.label, r.key, m.name, m.step, m.value from metrics m join runs r on r.id = m.run_id"
        ).fetchall()
    out = {
        f"{label}/{name}/{step}": repr(value)
        for label, _, name, step, value in rows
        if not name.endswith(TIMINGS + NOT_NUMBERS)
    }
    labels = {key: label for label, key, *_ in rows}
    for weights in sorted((folder / "runs").rglob("weights.pt")):
        state = torch.load(weights, map_location="cpu", weights_only=True)["state"]
        digest = hashlib.sha256()
        for name in sorted(state):
            digest.update(name.encode() + state[name].contiguous().numpy().tobytes())
        out[f"{labels.get(weights.parent.name, weights.parent.name)}/weights"] = digest.hexdigest()
    return out


def compare(a: Path, b: Path) -> int:
    fa, fb = fingerprint(a), fingerprint(b)
    differ = sorted(k for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k))
    for key in differ[:20]:
        print(f"differs: {key}: {fa.get(key)} vs {fb.get(key)}")
    metrics = sum(not k.endswith("/weights") for k in fa)
    networks = sum(k.endswith("/weights") for k in fa)
    verdict = "IDENTICAL" if not differ else f"{len(differ)} DIFFER"
    print(f"bit identity: {metrics} metrics and {networks} networks' weights compared: {verdict}")
    return 1 if differ else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("run").add_argument("folder", type=Path)
    both = sub.add_parser("compare")
    both.add_argument("a", type=Path)
    both.add_argument("b", type=Path)
    args = parser.parse_args()
    if args.command == "run":
        run(args.folder)
        return 0
    return compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())

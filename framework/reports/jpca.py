"""Rotational population dynamics across architectures: the ``jpca`` probe
(plugins/probes/jpca.py) on one network of each kind, side by side.

For each ``--nets`` entry (``STUDY:LABEL``; by default the feedforward posture-to-posture
net of Table 1, the recurrent posture-to-posture net of Table 2 (Fig. 13) and the
visual-target nets of Table 2: recurrent (Fig. 14), partially segregated (Fig. 15) and
fully segregated (Fig. 16)) its ``--seed-index``-th finished run (run order: seed 0
first), read from ``--db`` or, where that lacks the study, from the reference bundle.
The probe runs once per (run, probe config) — ``--set k=v`` as for ``callosum probe``
(``--set null=untrained``: the same probe on the run's untrained network) — its results
recorded in ``--db``; a config already done there (or in the bundle) is read, not rerun.

One row per network × reaching arm × fitted layer (``all``: every hidden unit together):
R² of the unconstrained, skew-symmetric (rotational) and symmetric fits of dX/dt = X M in
the top ``k`` PCs, skew / full, the share of the variance in the top jPC plane, its
rotation frequency (cycles per step) and period (steps), and the arm's mean movement
onset (steps after target onset) and share of padded window steps (before + after).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import pandas as pd

from callosum.framework.plugins import registry
from callosum.framework.probes import probe_key, store
from callosum.framework.probes.run import parse_sets, probe_once
from callosum.framework.provenance import code_of
from callosum.framework.reports import ReportError
from callosum.framework.store import results
from callosum.framework.store.bundle import load_bundle
from callosum.framework.store.db import connect
from callosum.framework.store.sources import has_study

NETS = (
    "table1:posture-to-posture",
    "table2:posture-to-posture (Fig. 13)",
    "table2:visual target (Fig. 14)",
    "table2:visual target (Fig. 15)",
    "table2:visual target (Fig. 16)",
)
"""The default networks: feedforward, recurrent (two tasks), partially and fully segregated."""
COLUMNS = ("r2_full", "r2_skew", "ratio", "r2_sym", "plane_variance", "frequency", "period")
HEAD = (
    "| net | architecture | run | arm | layer | units | k | R² full | R² skew | skew/full | R² sym "
    "| jPC plane var | f (cyc/step) | period | onset | padded |"
)


def source_of(study: str, db: str) -> Any:
    """Where ``study`` is: ``db`` when it holds it, else the reference bundle's engine."""
    if has_study(db, study):
        return db
    bundle = load_bundle()
    if bundle is not None and study in bundle.studies:
        return bundle.engine
    raise ReportError(f"no study {study!r} in {db} or the reference bundle")


def config_key(sets: list[str]) -> str:
    """The probe key ``callosum probe RUN jpca --set …`` records its results under."""
    component = registry().get("probe", "jpca")
    params = component.config(**parse_sets(sets)).model_dump(mode="json")
    return probe_key("jpca", params, code_of(component.factory))


def probe_rows(key: str, probe: str, db: str) -> pd.DataFrame:
    """The probe's rows on run ``key``: from ``db``, else from the bundle."""
    engines: list[Any] = [connect(db)]
    bundle = load_bundle()
    if bundle is not None:
        engines.append(bundle.engine)
    for engine in engines:
        frame = store.frame(engine, [key], "jpca")
        frame = frame[frame.probe_key == probe]
        if len(frame):
            return frame
    raise ReportError(f"jpca {probe[:8]} on run {key[:8]} left no rows (did it fail? `callosum show {key[:8]}`)")


def table(frame: pd.DataFrame) -> pd.DataFrame:
    """One row per (arm, layer) of a run's jpca rows: the fit values and the arm's onset and padding."""
    pop = frame[frame.unit == -1]
    fits = pop[pop.name.isin((*COLUMNS, "units", "k"))].pivot_table(
        index=["condition", "layer"], columns="name", values="value", aggfunc="first", sort=False
    )
    arm = pop[pop.layer == ""].pivot_table(
        index="condition", columns="name", values="value", aggfunc="first", sort=False
    )
    fits = fits.reset_index()
    fits["onset"] = fits.condition.map(arm["onset_step"]) if "onset_step" in arm else float("nan")
    padded = arm.get("padded_before", 0) + arm.get("padded_after", 0)
    fits["padded"] = fits.condition.map(padded) if isinstance(padded, pd.Series) else float("nan")
    return fits


def run(args: argparse.Namespace) -> None:
    sets = list(args.set or [])
    probe = config_key(sets)
    print(HEAD)
    print("|" + "---|" * HEAD.count(" | ") + "---|")
    for net in args.nets or NETS:
        study, sep, label = net.partition(":")
        if not sep:
            raise ReportError(f"--nets {net!r}: expected STUDY:LABEL")
        source = source_of(study, args.db)
        try:
            keys = results.labelled(study, label, db=source)
        except LookupError as error:
            raise ReportError(str(error.args[0]) if error.args else str(error)) from None
        if args.seed_index >= len(keys):
            raise ReportError(f"{net!r} has {len(keys)} finished runs; --seed-index {args.seed_index} is past them")
        key = keys[args.seed_index]
        if not probe_once(key, "jpca", sets, args.db, say=lambda line: print(line, file=sys.stderr), study=study):
            raise ReportError(f"jpca failed on run {key[:8]} ({net})")
        spec = results.run_spec(key, db=source)
        arch = spec.architecture.name if spec.architecture else "?"
        for _, r in table(probe_rows(key, probe, args.db)).iterrows():
            print(
                f"| {label} | {arch} | {key[:8]} | {r.condition} | {r.layer or 'all'} | {r.units:.0f} | {r.k:.0f} | "
                f"{r.r2_full:.3f} | {r.r2_skew:.3f} | {r.ratio:.3f} | {r.r2_sym:.3f} | {r.plane_variance:.3f} | "
                f"{r.frequency:.4f} | {r.period:.1f} | {r.onset:.1f} | {r.padded:.2f} |"
            )

"""The "Modular net with a gate" gate-clearance table of docs/results/beyond.md: the `gate-clearance`
probe's rows of studies/beyond/modular.toml (or ``--study``), one row per probed network.

Columns (plugins/probes/gate_clearance.py): `pearson_r`, `spearman_r` of the gate weight
with the body's clearance over all (trial, step) samples; `within_trial_r` the mean of
each trajectory's own r; `gate_near` / `gate_far` the mean gate weight below / above a
clearance of 1/3 segment, `share_near` the share of samples below it; with a danger
readout (the clearance-trained avoidance module), `danger_r` (readout vs clearance) and
`gate_danger_r` (gate vs readout). ``--figure`` draws the binned curves: mean gate weight
(solid) and danger readout (dashed) per clearance bin, one line per network, a colour
per label. Where the study ran the probe's nulls (``probe_nulls``), each net's rows for
its untrained and shuffled copies follow its own (the `variant` column); the figure draws
the trained nets.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from callosum.framework.reports import ReportError
from callosum.framework.reports.claims import TRAINED, study_rows

PROBE = "gate-clearance"


def table(df: pd.DataFrame) -> pd.DataFrame:
    """The probe's population rows, one row per (label, variant, run), one column per name."""
    scalar = df[(df.unit == -1) & (df.condition != "binned")]
    return scalar.pivot_table(
        index=["label", "variant", "run"], columns="name", values="value", sort=False, observed=True
    ).round(3)


def run(args: argparse.Namespace) -> None:
    with np.errstate(invalid="ignore"):
        rows = study_rows(args.study, args.db)
        df = rows[rows.probe == PROBE]
        print(table(df).to_string())
        if args.figure:
            figure(df[df.variant == TRAINED], args.figure)


def figure(df: pd.DataFrame, path: str) -> None:
    from callosum.framework.figures import pyplot, save

    plt = pyplot()
    binned = df[(df.unit == -1) & (df.condition == "binned")]
    if not len(binned):
        raise ReportError("no binned gate-clearance rows to draw (a probe run of an older version?)")
    fig, ax = plt.subplots(figsize=(6.2, 4.4), layout="constrained")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (label, rows) in enumerate(binned.groupby("label", sort=False)):
        color = colors[k % len(colors)]
        for i, (_, run) in enumerate(rows.groupby("run", sort=False)):
            by = run.pivot_table(index="step", columns="name", values="value")
            keep = by["bin_samples"] >= 20  # bins with too few samples say nothing
            x = by["bin_clearance"][keep]
            ax.plot(x, by["gate_by_clearance"][keep], "-o", ms=2.5, color=color, label=label if i == 0 else None)
            if "danger_by_clearance" in by:
                ax.plot(x, by["danger_by_clearance"][keep], "--", lw=1, color=color)
    ax.axvline(1 / 3, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("clearance (segment lengths; 0 = contact)", fontsize=8)
    ax.set_ylabel("mean gate weight g (solid)\nmean danger readout (dashed)", fontsize=8)
    ax.set_ylim(0, 1)
    ax.tick_params(labelsize=7)
    ax.grid(linewidth=0.4, alpha=0.5)
    fig.legend(fontsize=6.5, loc="outside lower center", ncol=1, frameon=False)
    ax.set_title("gate weight against clearance along each net's closed-loop trajectories", fontsize=8.5)
    save(fig, Path(path), dpi=130)

"""The "Exclusively bilateral units" table of docs/results/beyond.md: `bimanual` probe class counts of
studies/beyond/bilateral_search.toml (or ``--study``) per configuration and seed, beside
each net's reached rate.

Classes (plugins/probes/bimanual.py; docs/decisions.md, "Exclusively bilateral units"):
a unit is *modulated* in a condition (left hand alone, right hand alone, both hands)
when the permutation ANOVA of its initial response over the condition's movement
directions (pairs, for both hands), F summed over the grid starts, gives p < 0.05 and the
range of its direction means is at least 0.02; `excl. bilateral` = modulated with both
hands moving but in neither unilateral condition. The last line names the first
configuration, in study order, with an exclusively bilateral unit in any seed. Where the
study ran the probe's nulls (``probe_nulls``: the same net at its initial weights, and
with its weights shuffled within each block), each null's count of exclusively bilateral
units stands beside the trained net's: the control for "training made them".
``--figure`` draws the class counts as stacked bars, one per network (configuration and
seed), as shares of its units.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from callosum.framework.reports.claims import TRAINED, nulls_in, study_rows
from callosum.framework.store import results

CLASSES = ("none", "left-only", "right-only", "both", "exclusively-bilateral")


def class_counts(rows: pd.DataFrame) -> dict[str, int]:
    """Units per class in one network's ``bimanual`` count rows."""
    return {c: int(rows[rows.condition == c].value.sum()) for c in CLASSES}


def run(args: argparse.Namespace) -> None:
    runs = results.summary(args.study, db=args.db).set_index("run")
    seeds = results.runs(args.study, db=args.db).set_index("run")["seed"]
    df = study_rows(args.study, args.db)
    counts = df[(df.probe == "bimanual") & (df.unit == -1) & (df.name == "count")]
    trained = counts[counts.variant == TRAINED]
    nulls = nulls_in(counts)
    extra = "".join(f" excl., {v} |" for v in nulls)
    print(
        f"| configuration | seed | units | reached % | none | left-only | right-only | both | excl. bilateral |{extra}"
    )
    print("|---|---|---|---|---|---|---|---|---|" + "---|" * len(nulls))
    first, total, in_nulls = None, 0, dict.fromkeys(nulls, 0)
    shares: list[tuple[str, dict[str, int]]] = []
    for (label, run), rows in trained.groupby(["label", "run"], sort=False, observed=True):
        n = class_counts(rows)
        shares.append((f"{label}, seed {seeds.get(run, '?')}", n))
        total += n["exclusively-bilateral"]
        if n["exclusively-bilateral"] and first is None:
            first = label
        control = []
        for v in nulls:
            own = counts[(counts.run == run) & (counts.variant == v)]
            k = class_counts(own)["exclusively-bilateral"] if len(own) else None
            in_nulls[v] += k or 0
            control.append("—" if k is None else str(k))
        reached = 100 * runs.loc[run, "reached"] if run in runs.index else float("nan")
        print(
            f"| {label} | {seeds.get(run, '?')} | {sum(n.values())} | {reached:.1f} | "
            + " | ".join(str(n[c]) for c in CLASSES)
            + " |"
            + "".join(f" {c} |" for c in control)
        )
    n_nets = trained.run.nunique()
    print()
    print(
        f"exclusively bilateral units: {total} in {n_nets} networks; first configuration with any: "
        f"{first if first else 'none'}"
    )
    for v in nulls:
        print(f"in the same networks {v} (the null): {in_nulls[v]}")
    if args.figure:
        figure(shares, args.figure)


COLORS = {
    "none": "#dddddd",
    "left-only": "#1f77b4",
    "right-only": "#ff7f0e",
    "both": "#7f7f7f",
    "exclusively-bilateral": "#d62728",
}


def figure(nets: list[tuple[str, dict[str, int]]], path: str) -> None:
    """One stacked bar per network: the share of its units in each class, the count of
    exclusively bilateral units written beside any bar that has some."""
    from callosum.framework.figures import pyplot, save

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 0.17 * len(nets) + 1.2), layout="constrained")
    y = list(range(len(nets)))[::-1]
    left = [0.0] * len(nets)
    for c in CLASSES:
        share = [n[c] / max(1, sum(n.values())) for _, n in nets]
        ax.barh(y, share, left=left, height=0.8, color=COLORS[c], label=c)
        left = [a + b for a, b in zip(left, share)]
    for yy, (_, n) in zip(y, nets):
        if n["exclusively-bilateral"]:
            ax.text(1.01, yy, f"{n['exclusively-bilateral']} excl.", va="center", fontsize=6, color=COLORS[c])
    ax.set_yticks(y, [f"{name} ({sum(n.values())})" for name, n in nets], fontsize=6)
    ax.set_xlim(0, 1.1)
    ax.set_xlabel("share of the network's units (units in brackets)", fontsize=7)
    ax.tick_params(axis="x", labelsize=7)
    fig.legend(fontsize=6.5, ncol=len(CLASSES), loc="outside upper center", frameon=False)
    save(fig, Path(path), dpi=130)

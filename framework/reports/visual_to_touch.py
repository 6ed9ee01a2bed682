"""The "Visual→somatotopic task" table of docs/results/beyond.md: receptive-field probe results of
studies/beyond/visual_to_touch.toml (or ``--study``), one row per probed network and seed,
beside its reached rate.

Columns (the `receptive-field` probe's population rows; docs/decisions.md, "Probes"):
reached / reached_strict on the run's evaluation half; the share of units with a
significant somatotopic field, and with a significant visual field for each hand;
`bimodal` the share of (unit, posture) pairs significant in both; `coherence r` the mean,
over bimodal pairs, of the correlation between a unit's somatotopic field and its
response to a visual target on the same surface points; `coherent` the share of bimodal
pairs with r > 0.5; `median r` over bimodal pairs (from the per-unit rows). Where the
study ran the probe's nulls (``probe_nulls``), each null's `coherence r` (the same probe
on the net at its initial weights, and with its weights shuffled within each block)
stands beside the trained net's. ``--figure`` also draws each network's distribution of
r over its bimodal pairs (its seeds pooled).
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd

from callosum.framework.reports.claims import TRAINED, nulls_in, study_rows
from callosum.framework.store import results


def run(args: argparse.Namespace) -> None:
    coherence: dict[str, list[np.ndarray]] = {}
    metrics = results.metrics(args.study, db=args.db)
    rates = metrics[metrics.name.isin(["reached", "reached_strict"])].pivot_table(
        index="run", columns="name", values="value"
    )
    seeds = results.runs(args.study, db=args.db).set_index("run")["seed"]
    every = study_rows(args.study, args.db)
    every = every[every.probe == "receptive-field"]
    df = every[every.variant == TRAINED]
    pop = df[df.unit == -1]
    nulls = nulls_in(every)
    print(
        "| network | seed | reached % | reached_strict % | somatotopic sig. | visual-left sig. | visual-right sig. "
        "| bimodal | coherence r | median r | coherent (r > 0.5) |" + "".join(f" coherence r, {v} |" for v in nulls)
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|" + "---|" * len(nulls))
    order = {label: i for i, label in enumerate(pd.unique(pop.label))}
    runs = sorted(
        pop.groupby(["label", "run"], sort=False, observed=True), key=lambda g: (order[g[0][0]], seeds[g[0][1]])
    )
    for (label, key), rows in runs:
        value = lambda name, cond: float(rows[(rows.name == name) & (rows.condition == cond)].value.iloc[0])  # noqa: E731
        units = df[(df.run == key) & (df.unit >= 0)]
        bim = units[(units.name == "bimodal") & (units.condition == "bimodal")].set_index(["unit", "step"]).value
        coh = units[(units.name == "coherence") & (units.condition == "bimodal")].set_index(["unit", "step"]).value
        r = coh[bim.reindex(coh.index).fillna(0) > 0].to_numpy(dtype=float)
        coherence.setdefault(label, []).append(r)
        control = []
        for v in nulls:
            own = every[(every.run == key) & (every.variant == v) & (every.unit == -1)]
            own = own[(own.name == "mean_coherence") & (own.condition == "bimodal")]
            control.append(f" {float(own.value.iloc[0]):.3f} |" if len(own) else " — |")
        print(
            f"| {label} | {seeds[key]} | {100 * rates.loc[key, 'reached']:.2f} | {100 * rates.loc[key, 'reached_strict']:.2f} "
            f"| {value('significant_fraction', 'somatotopic'):.3f} "
            f"| {value('significant_fraction', 'visual-left'):.3f} "
            f"| {value('significant_fraction', 'visual-right'):.3f} "
            f"| {value('bimodal_fraction', 'bimodal'):.3f} | {value('mean_coherence', 'bimodal'):.3f} "
            f"| {np.nanmedian(r) if len(r) else float('nan'):.3f} | {value('coherent_fraction', 'bimodal'):.3f} |"
            + "".join(control)
        )

    if args.figure:
        figure({label: np.concatenate(parts) for label, parts in coherence.items()}, args.figure)


def figure(coherence: dict[str, np.ndarray], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.2))
    bins = np.linspace(-1, 1, 21)
    for label, r in coherence.items():
        ax.hist(
            r[np.isfinite(r)],
            bins=bins.tolist(),
            histtype="step",
            lw=1.5,
            density=True,
            label=f"{label} (mean {np.nanmean(r):.2f})",
        )
    ax.axvline(0.5, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("coherence r (somatotopic field vs visual response on the same surface points)")
    ax.set_ylabel("density over bimodal (unit, posture) pairs")
    ax.legend(fontsize=7, loc="upper left")
    ax.tick_params(labelsize=7)
    ax.xaxis.label.set_fontsize(7)
    ax.yaxis.label.set_fontsize(7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)

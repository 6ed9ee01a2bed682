"""The README's "Visual→somatotopic task" table: receptive-field probe results of
studies/visual_to_touch.toml, one row per probed network, beside its reached rate.

    python reports/visual_to_touch.py [--db URL]

Columns (the `receptive-field` probe's population rows; docs/decisions.md, "Probes"):
reached / reached_strict on the run's evaluation half; the share of units with a
significant somatotopic field, and with a significant visual field for each hand;
`bimodal` the share of (unit, posture) pairs significant in both; `coherence r` the mean,
over bimodal pairs, of the correlation between a unit's somatotopic field and its
response to a visual target on the same surface points; `coherent` the share of bimodal
pairs with r > 0.5; `median r` over bimodal pairs (from the per-unit rows).
"""

from __future__ import annotations

import argparse

import numpy as np

from callosum.framework.store import results

STUDY = "visual_to_touch"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", default="sqlite:///results.db")
    parser.add_argument("--study", default=STUDY)
    args = parser.parse_args()
    summary = results.summary(args.study, db=args.db).set_index("label")
    df = results.probes(args.study, probe="receptive-field", db=args.db)
    pop = df[df.unit == -1]
    print(
        "| network | reached % | reached_strict % | somatotopic sig. | visual-left sig. | visual-right sig. "
        "| bimodal | coherence r | median r | coherent (r > 0.5) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for label, rows in pop.groupby("label", sort=False):
        value = lambda name, cond: float(rows[(rows.name == name) & (rows.condition == cond)].value.iloc[0])  # noqa: E731
        units = df[(df.label == label) & (df.unit >= 0)]
        bim = units[(units.name == "bimodal") & (units.condition == "bimodal")].set_index(["unit", "step"]).value
        coh = units[(units.name == "coherence") & (units.condition == "bimodal")].set_index(["unit", "step"]).value
        r = coh[bim.reindex(coh.index).fillna(0) > 0]
        run = summary.loc[label]
        print(
            f"| {label} | {100 * run['reached']:.2f} | {100 * run['reached_strict']:.2f} "
            f"| {value('significant_fraction', 'somatotopic'):.3f} "
            f"| {value('significant_fraction', 'visual-left'):.3f} "
            f"| {value('significant_fraction', 'visual-right'):.3f} "
            f"| {value('bimodal_fraction', 'bimodal'):.3f} | {value('mean_coherence', 'bimodal'):.3f} "
            f"| {np.nanmedian(r) if len(r) else float('nan'):.3f} | {value('coherent_fraction', 'bimodal'):.3f} |"
        )


if __name__ == "__main__":
    main()

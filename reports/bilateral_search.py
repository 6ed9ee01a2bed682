"""The README's "Exclusively bilateral units" table: `bimanual` probe class counts of
studies/bilateral_search.toml per configuration and seed, beside each net's reached rate.

    python reports/bilateral_search.py [--db URL]

Classes (plugins/probes/bimanual.py; docs/decisions.md, "Exclusively bilateral units"):
a unit is *modulated* in a condition (left hand alone, right hand alone, both hands)
when the permutation ANOVA of its initial response over the condition's movement
directions (pairs, for both hands), F summed over the grid starts, gives p < 0.05 and the
range of its direction means is at least 0.02; `excl. bilateral` = modulated with both
hands moving but in neither unilateral condition. The last line names the first
configuration, in study order, with an exclusively bilateral unit in any seed.
"""

from __future__ import annotations

import argparse

from callosum.framework.store import results

STUDY = "bilateral_search"
CLASSES = ("none", "left-only", "right-only", "both", "exclusively-bilateral")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", default="sqlite:///results.db")
    parser.add_argument("--study", default=STUDY)
    args = parser.parse_args()
    runs = results.summary(args.study, db=args.db).set_index("run")
    seeds = results.runs(args.study, db=args.db).set_index("run")["seed"]
    df = results.probes(args.study, probe="bimanual", db=args.db)
    counts = df[(df.unit == -1) & (df.name == "count")]
    print("| configuration | seed | units | reached % | none | left-only | right-only | both | excl. bilateral |")
    print("|---|---|---|---|---|---|---|---|---|")
    first, total = None, 0
    for (label, run), rows in counts.groupby(["label", "run"], sort=False):
        n = {c: int(rows[rows.condition == c].value.sum()) for c in CLASSES}
        total += n["exclusively-bilateral"]
        if n["exclusively-bilateral"] and first is None:
            first = label
        reached = 100 * runs.loc[run, "reached"] if run in runs.index else float("nan")
        print(
            f"| {label} | {seeds.get(run, '?')} | {sum(n.values())} | {reached:.1f} | "
            + " | ".join(str(n[c]) for c in CLASSES)
            + " |"
        )
    n_nets = counts.run.nunique()
    print()
    print(
        f"exclusively bilateral units: {total} in {n_nets} networks; first configuration with any: "
        f"{first if first else 'none'}"
    )


if __name__ == "__main__":
    main()

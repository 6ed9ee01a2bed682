"""The tables of a MotorNet study's results: ``python -m callosum_motornet.report STUDY [--db URL]``.

Read from the results database (default ``sqlite:///results.db``, as ``callosum run``
writes): per architecture (the run's label), mean over its seeds and, in brackets, the
seeds' range —

- **outcomes**: the evaluation's rates (``reached``; ``reached_strict``: an uncued hand
  held too; ``colliding``), mean steps and the last ``train_loss``;
- **tuning**: ``motornet-tuning``'s population rows per cue (one hand, the other or both),
  trained beside its untrained null and its lesioned variants: the fraction of units
  cosine-tuned (R² ≥ its ``r2_tuned``), the median R², the tuned PDs' mean resultant
  length, that of their doubled angles (bimodality) and its axis, and the widest empty arc;
- **pd octants**: the tuned units' PDs per 45° octant, summed over seeds;
- **hands**: each hand per cue, intact and with the commissure cut: a cued hand's reached
  fraction, a holding hand's held fraction, and either's final error in cm;
- **two arms** (two-armed bodies): the share of units tuned to one hand's movements that
  are tuned to the other's too, and the circular correlation of their two PDs, trained
  and for each null;
- **posture fields**: ``posture-field``'s planar R² per hand, the share of each field
  saturated, the safe share of the grid and the share read at rest;
- **fixed points**: ``fixed-points``' stable, saddle and unstable points per input and
  the largest spectral radius;
- **closed-loop fixed points**: ``motornet-closed-loop-fixed-points`` per cue, trained
  and untrained: stable points per reach, the share of reaches that end at one (after
  the movement's steps) and that settle at one (run on), the stable and the saddle
  points' spectral radius and the share of kicks each brings back (MotorNet's muscle has
  a kink at rest, so the one-sided Jacobian's class and the kicks can disagree), the
  cued hand's distance from its
  target at the end and at the stable point (cm), and the fastest joint at the end (deg/s);
- **lesion**: the ``lesion`` probe's reached and colliding rates, intact (fraction 0)
  and cut (1), for each reading of a cut (``zero``, or the ``mean`` activity it carried).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pandas as pd

from callosum.framework.probes import store
from callosum.framework.store import results
from callosum.framework.store.reading import engine_for

OUTCOMES = ("reached", "reached_strict", "colliding", "mean_steps")
TUNING = ("tuned", "r2_median", "pd_resultant", "pd_bimodal", "pd_axis", "pd_max_gap")


def variant(config: dict) -> str:
    """A probe config's name in the tables: trained, a null, or the blocks it cuts."""
    cut = f" ({config['cut']})" if config.get("cut") not in (None, "zero") else ""
    if config.get("null"):
        return str(config["null"]) + cut
    if config.get("lesion"):
        return "cut " + " ".join(config["lesion"]) + cut
    return "trained" + cut


def summary(frame: pd.DataFrame, by: list[str], digits: int = 2) -> pd.DataFrame:
    """Mean over seeds with the seeds' range, one cell per group and value column."""
    grouped = frame.groupby(by, sort=False)["value"]
    mean, lo, hi = grouped.mean(), grouped.min(), grouped.max()
    cells = [
        f"{m:.{digits}f}" if lo_ == hi_ else f"{m:.{digits}f} [{lo_:.{digits}f}, {hi_:.{digits}f}]"
        for m, lo_, hi_ in zip(mean, lo, hi)
    ]
    return pd.Series(cells, index=mean.index, name="value").reset_index()


def probe_rows(study: str, db: str) -> pd.DataFrame:
    """The study's probe rows, each with its run's seed and its config's variant."""
    tidy = results.probes(study, db=db)
    runs = results.runs(study, db=db).set_index("run")
    with engine_for(db) as engine:
        configs = store.probe_runs(engine, tidy["run"].unique())
    # a probe config run again by newer code: its last finished run only
    configs = configs[configs["status"] == "finished"].drop_duplicates(["run", "probe", "config"], keep="last")
    named = {(r.run, r.probe_key): variant(json.loads(r.config)) for r in configs.itertuples()}
    keep = [k in named for k in zip(tidy["run"], tidy["probe_key"])]
    tidy = tidy[keep].copy()
    tidy["variant"] = [named[k] for k in zip(tidy["run"], tidy["probe_key"])]
    tidy["seed"] = tidy["run"].map(runs["seed"])
    return tidy


def tables(study: str, db: str) -> dict[str, pd.DataFrame]:
    metrics = results.metrics(study, db=db)
    out: dict[str, pd.DataFrame] = {}
    final = metrics[metrics["name"].isin(OUTCOMES)]
    loss = metrics[metrics["name"] == "train_loss"]
    loss = loss[loss["step"] == loss.groupby("run")["step"].transform("max")]
    both = pd.concat([final, loss.assign(name="final_train_loss")])
    out["outcomes"] = summary(both, ["label", "name"]).pivot(index="label", columns="name", values="value")
    probes = probe_rows(study, db)
    tuning = probes[(probes["probe"] == "motornet-tuning") & (probes["unit"] == -1)]
    scalar = tuning[tuning["name"].isin(TUNING)]
    table = summary(scalar, ["label", "condition", "variant", "name"])
    out["tuning"] = table.pivot(index=["label", "condition", "variant"], columns="name", values="value")
    octants = tuning[(tuning["name"] == "pd_octant") & (tuning["variant"] == "trained")]
    counts = octants.groupby(["label", "condition", "step"], sort=False)["value"].sum().astype(int)
    out["pd octants (trained)"] = counts.unstack("step").rename(columns=lambda k: f"{45 * k}°")
    kept = tuning["variant"].eq("trained") | tuning["variant"].str.startswith("cut")
    hands = tuning[tuning["name"].isin(("reached", "held", "final_error")) & kept]
    hands = hands.assign(value=lambda f: f["value"].where(f["name"] != "final_error", 100 * f["value"]))
    hands = hands.rename(columns={"side": "hand"})
    table = summary(hands, ["label", "variant", "condition", "hand", "name"])
    out["hands"] = table.pivot(index=["label", "variant", "condition", "hand"], columns="name", values="value")
    units = probes[(probes["probe"] == "motornet-tuning") & (probes["unit"] >= 0)]
    if {"left", "right"} <= set(units["condition"]):
        out["two arms"] = two_arms(units)
    fields = probes[(probes["probe"] == "posture-field") & (probes["variant"] == "trained")]
    if len(fields):
        population = fields[(fields["unit"] == -1) & fields["name"].isin(("mean_r2", "safe_share", "rest_share"))]
        saturated = fields[fields["name"] == "saturated"].groupby(["run", "label", "condition"], sort=False)["value"]
        saturated = saturated.mean().reset_index().assign(name="saturated")
        table = summary(pd.concat([population, saturated]), ["label", "condition", "name"])
        out["posture fields"] = table.pivot(index=["label", "condition"], columns="name", values="value")
    points = probes[(probes["probe"] == "fixed-points") & (probes["unit"] == -1) & (probes["variant"] == "trained")]
    points = points[points["name"].isin(("n_stable", "n_saddle", "n_unstable", "max_radius"))]
    if len(points):
        table = summary(points, ["label", "condition", "name"])
        out["fixed points"] = table.pivot(index=["label", "condition"], columns="name", values="value")
    loop = closed_loop(probes[probes["probe"] == "motornet-closed-loop-fixed-points"])
    if loop is not None:
        out["closed-loop fixed points"] = loop
    lesion = probes[(probes["probe"] == "lesion") & (probes["unit"] == -1)]
    if len(lesion):
        fraction = lesion[lesion["name"] == "fraction"][["run", "probe_key", "condition", "step", "value"]]
        fraction = fraction.rename(columns={"value": "fraction"})
        rates = lesion[lesion["name"].isin(("reached", "colliding"))].merge(
            fraction, on=["run", "probe_key", "condition", "step"]
        )
        rates = rates.assign(name=rates["name"] + " at " + rates["fraction"].map("{:g}".format))
        table = summary(rates, ["label", "condition", "variant", "name"])
        out["lesion"] = table.pivot(index=["label", "condition", "variant"], columns="name", values="value")
    return out


def closed_loop(rows: pd.DataFrame) -> pd.DataFrame | None:
    """Per label, variant and cue: the closed-loop probe's per-cue shares and its
    per-reach means (over reaches, then seeds), its stable points' radius and returns."""
    if not len(rows):
        return None
    rows = rows.assign(cue=rows["condition"].str.split(":").str[0])
    per_cue = rows[(rows["step"] == -1) & ~rows["condition"].str.contains(":")]
    per_reach = rows[(rows["step"] >= 0) & ~rows["condition"].str.contains(":")]
    per_reach = per_reach[per_reach["name"].isin(("end_hand_error", "point_hand_error", "end_speed"))]
    per_reach = per_reach.assign(value=lambda f: f["value"].where(f["name"] == "end_speed", 100 * f["value"]))
    points = rows[rows["condition"].str.contains(":")]
    wide = points.pivot_table(
        index=["run", "label", "variant", "cue", "condition", "step"], columns="name", values="value"
    )
    kept = []
    for c, kind in enumerate(("stable", "saddle")):
        points = wide[wide["class"] == c].reset_index()
        kept += [
            points.assign(name=f"{kind} radius", value=points["radius"]),
            points.assign(name=f"{kind} returns", value=points["returns"]),
        ]
    parts = [per_cue, per_reach] + kept
    seeds = pd.concat(parts).groupby(["run", "label", "variant", "cue", "name"], sort=False)["value"].mean()
    table = summary(seeds.reset_index(), ["label", "variant", "cue", "name"])
    return table.pivot(index=["label", "variant", "cue"], columns="name", values="value")


def two_arms(units: pd.DataFrame) -> pd.DataFrame:
    """Per run and variant, of the units cosine-tuned (R² ≥ 0.7) to one hand's movements
    or the other's: the share tuned to both (``either arm``), and the circular
    correlation of their left and right PDs (``pd circular r``)."""
    wide = units.pivot_table(index=["run", "label", "variant", "unit"], columns=["condition", "name"], values="value")
    rows = []
    for (run, label, kind), group in wide.groupby(level=["run", "label", "variant"], sort=False):
        tuned = {hand: group[(hand, "r2")].fillna(0.0) >= 0.7 for hand in ("left", "right")}
        either, both = tuned["left"] | tuned["right"], tuned["left"] & tuned["right"]
        a, b = np.deg2rad(group[("left", "pd")][both]), np.deg2rad(group[("right", "pd")][both])
        rows.append((label, kind, "either arm", float(both.sum() / max(either.sum(), 1))))
        rows.append((label, kind, "pd circular r", circular_r(a.to_numpy(), b.to_numpy())))
    frame = pd.DataFrame(rows, columns=["label", "variant", "name", "value"])
    table = summary(frame, ["label", "variant", "name"])
    return table.pivot(index=["label", "variant"], columns="name", values="value")


def circular_r(a: np.ndarray, b: np.ndarray) -> float:
    """The circular correlation of two angle samples (radians; Fisher & Lee's): NaN for fewer than 3."""
    if len(a) < 3:
        return float("nan")
    sa, sb = np.sin(a - np.angle(np.exp(1j * a).mean())), np.sin(b - np.angle(np.exp(1j * b).mean()))
    return float((sa * sb).sum() / np.sqrt((sa**2).sum() * (sb**2).sum()))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study")
    parser.add_argument("--db", default="sqlite:///results.db")
    args = parser.parse_args(argv)
    with pd.option_context("display.width", 200, "display.max_columns", 20, "display.max_colwidth", 40):
        for name, table in tables(args.study, args.db).items():
            print(f"\n== {args.study}: {name}\n{table.to_string()}")


if __name__ == "__main__":
    main()

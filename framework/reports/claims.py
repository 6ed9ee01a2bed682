"""The dissertation's claims about its networks' units, beside what the probes measure.

``callosum report claims [STUDY] [--db URL] [--file F]`` reads the probe results of the
probe study (``studies/probes/probes.toml``: only the probe configs it names now, run by
today's code) and prints one row per claim of §3.3–3.4 and §4.6–4.7: the claim, the
network, and the measured values that answer it. The claims table of
docs/results/probes.md is this command's output; nothing here is typed in by hand.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from callosum.framework.store.db import DEFAULT_URL

FF_P2P, FF_TOUCH = "feedforward, posture-to-posture", "feedforward, self-touching"
FIG16, FIG19 = "visual target (Fig. 16)", "dual task (visual target) (Fig. 19)"


@dataclass(frozen=True)
class Measure:
    """One number: the probe rows of ``run`` (a label) with this ``name``, ``condition``
    (and ``layer`` when given), reduced by ``how`` (mean, sum, first, last)."""

    short: str
    run: str
    probe: str
    name: str
    condition: str | None = None
    layer: str | None = None
    how: str = "mean"

    def value(self, rows: pd.DataFrame) -> float:
        sel = rows[(rows["label"] == self.run) & (rows["probe"] == self.probe) & (rows["name"] == self.name)]
        if self.condition is not None:
            sel = sel[sel["condition"] == self.condition]
        if self.layer is not None:
            sel = sel[sel["layer"] == self.layer]
        values = sel.sort_values("step", kind="stable")["value"].to_numpy(dtype=float)
        if not len(values):
            return float("nan")
        if self.how in ("first", "last"):  # along step: a lesion's fraction 0 (intact) or 1
            return float(values[0 if self.how == "first" else -1])
        return float(np.nansum(values) if self.how == "sum" else np.nanmean(values))


CLAIMS: list[tuple[str, list[Measure]]] = [
    (
        "FF hidden layer 2 falls to a low constant once the danger of collision has passed",
        [
            Measure("h2 change after last danger", FF_P2P, "time-course", "change", "last danger", "h2"),
            Measure("h2 after", FF_P2P, "time-course", "after", "last danger", "h2"),
            Measure("h1 change", FF_P2P, "time-course", "change", "last danger", "h1"),
            Measure("trials", FF_P2P, "time-course", "change_trials"),
        ],
    ),
    (
        "collision status is decodable from FF hidden units, not explicitly from recurrent ones",
        [
            Measure("FF hidden", FF_P2P, "collision-decoder", "accuracy", "hidden"),
            Measure("FF input", FF_P2P, "collision-decoder", "accuracy", "input"),
            Measure("FF majority", FF_P2P, "collision-decoder", "majority_accuracy"),
            Measure("Fig. 16 hidden", FIG16, "collision-decoder", "accuracy", "hidden"),
            Measure("Fig. 16 input", FIG16, "collision-decoder", "accuracy", "input"),
        ],
    ),
    (
        "PDs depend strongly on the starting posture, some by 180°",
        [
            Measure(
                "FF units with PD range > 90°",
                FF_P2P,
                "preferred-direction",
                "fraction_pd_range_over_90_initial",
                "left",
            ),
            Measure("FF max range", FF_P2P, "preferred-direction", "max_pd_range_initial", "left"),
            Measure("Fig. 16 > 90°", FIG16, "preferred-direction", "fraction_pd_range_over_90_initial", "left"),
            Measure("Fig. 16 max", FIG16, "preferred-direction", "max_pd_range_initial", "left"),
            Measure("FF cosine-tuned", FF_P2P, "preferred-direction", "cosine_tuned_fraction_initial", "left"),
            Measure("Fig. 16 cosine-tuned", FIG16, "preferred-direction", "cosine_tuned_fraction_initial", "left"),
        ],
    ),
    (
        "most units have PDs for either arm",
        [
            Measure("FF", FF_P2P, "preferred-direction", "fraction_tuned_both_arms_initial"),
            Measure("Fig. 16", FIG16, "preferred-direction", "fraction_tuned_both_arms_initial"),
        ],
    ),
    (
        "left and right PDs are uncorrelated",
        [
            Measure("FF circular r", FF_P2P, "preferred-direction", "left_right_circular_corr_initial"),
            Measure("Fig. 16 circular r", FIG16, "preferred-direction", "left_right_circular_corr_initial"),
        ],
    ),
    (
        "some PDs change by > 45° between conditions",
        [
            Measure(
                "FF, left vs parallel",
                FF_P2P,
                "preferred-direction",
                "fraction_change_over_45_initial",
                "left>parallel",
            ),
            Measure(
                "Fig. 16, left vs parallel",
                FIG16,
                "preferred-direction",
                "fraction_change_over_45_initial",
                "left>parallel",
            ),
        ],
    ),
    (
        "bilateral responses are weighted sums of unilateral ones",
        [
            Measure("FF mean R²", FF_P2P, "bimanual", "mean_r2"),
            Measure("Fig. 16 mean R²", FIG16, "bimanual", "mean_r2"),
            Measure("FF weights undefined", FF_P2P, "bimanual", "weights_undefined", how="sum"),
            Measure("Fig. 16 weights undefined", FIG16, "bimanual", "weights_undefined", how="sum"),
        ],
    ),
    (
        "no exclusively bilateral units",
        [
            Measure("FF count", FF_P2P, "bimanual", "count", "exclusively-bilateral", how="sum"),
            Measure("Fig. 16 count", FIG16, "bimanual", "count", "exclusively-bilateral", how="sum"),
        ],
    ),
    (
        "posture fields are sharply bounded",
        [
            Measure("FF saturated share", FF_P2P, "posture-field", "saturated"),
            Measure("FF planar R² (left)", FF_P2P, "posture-field", "mean_r2", "left"),
            Measure("Fig. 16 saturated", FIG16, "posture-field", "saturated"),
        ],
    ),
    (
        "somatotopic fields are bilateral and patch-like",
        [
            Measure("FF touch bilateral share", FF_TOUCH, "receptive-field", "bilateral_fraction", "somatotopic"),
            Measure("FF touch patches", FF_TOUCH, "receptive-field", "mean_patches", "somatotopic"),
            Measure("Fig. 19 bilateral", FIG19, "receptive-field", "bilateral_fraction", "somatotopic"),
        ],
    ),
    (
        "bimodal fields are not coherent",
        [
            Measure("Fig. 19 bimodal share", FIG19, "receptive-field", "bimodal_fraction", "bimodal"),
            Measure("mean coherence r", FIG19, "receptive-field", "mean_coherence", "bimodal"),
            Measure("coherent share", FIG19, "receptive-field", "coherent_fraction", "bimodal"),
        ],
    ),
    (
        "commissural lesion is catastrophic",
        [
            Measure("Fig. 16 reached, left->right cut", FIG16, "lesion", "reached", "left->right", how="last"),
            Measure("right->left cut", FIG16, "lesion", "reached", "right->left", how="last"),
            Measure("half-intact fraction (left->right)", FIG16, "lesion", "half_intact_fraction", "left->right"),
        ],
    ),
    (
        "direct input→output lesion is disastrous for FF self-touching",
        [
            Measure("reached, input->out cut", FF_TOUCH, "lesion", "reached", "input->out", how="last"),
            Measure("intact", FF_TOUCH, "lesion", "reached", "input->out", how="first"),
            Measure("h2->out cut", FF_TOUCH, "lesion", "reached", "h2->out", how="last"),
        ],
    ),
    (
        "(beyond) the settled state sits at a stable fixed point",
        [
            Measure("Fig. 16 stable points", FIG16, "fixed-points", "n_stable", "withheld"),
            Measure("settled distance", FIG16, "fixed-points", "settled_distance", "withheld"),
            Measure("saddles (all inputs)", FIG16, "fixed-points", "n_saddle", how="sum"),
        ],
    ),
]


def latest(rows: pd.DataFrame) -> pd.DataFrame:
    """Only the most recently recorded config of each probe on each run: a probe whose
    code or config changed is rerun under a new key, and its old rows must not be
    averaged in with the new."""
    if rows.empty:
        return rows
    last = rows.groupby(["run", "probe"])["probe_key"].transform("last")
    return rows[rows["probe_key"] == last]


def current(rows: pd.DataFrame, study_file: Path) -> pd.DataFrame:
    """Only the probe configs the study file names now, run by today's code (their keys
    hash the config and the code): rows of an older config or code are left out."""
    from callosum.framework.probes import probe_key
    from callosum.framework.study import load_study

    study = load_study(study_file)
    keys = {(spec.key, probe_key(ref.name, ref.params, ref.code)) for spec in study.runs for ref in spec.probes}
    return rows[[pair in keys for pair in zip(rows["run"], rows["probe_key"])]]


def claims_table(study: str = "probes", db: str = DEFAULT_URL, study_file: Path | None = None) -> pd.DataFrame:
    """One row per claim: the claim and its measured values (``short = value`` pairs),
    from the probe configs of ``study_file`` (default ``studies/**/STUDY.toml`` when it
    exists, else the latest config of each probe on each run)."""
    from callosum.framework.store import results

    rows = results.probes(study, db=db)
    default = next(iter(sorted(Path("studies").rglob(f"{study}.toml"))), None)
    study_file = study_file or default
    rows = current(rows, study_file) if study_file is not None else latest(rows)
    out = []
    for claim, measures in CLAIMS:
        cells = [f"{m.short} = {m.value(rows):.3g}" for m in measures]
        out.append({"dissertation says": claim, "callosum measures": "; ".join(cells)})
    return pd.DataFrame(out)


def run(args: argparse.Namespace) -> None:
    for _, row in claims_table(args.study, args.db, args.file).iterrows():
        print(f"| {row['dissertation says']} | {row['callosum measures']} |")

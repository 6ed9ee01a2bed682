"""The bodies beside each other (issue 30): outcome rates of every run of the one-arm and
three-link studies, and their posture fields (hand-space and joint-space R²).

    callosum run studies/bodies/one_arm.toml && callosum run studies/bodies/three_link.toml
    callosum report bodies
"""

from __future__ import annotations

import argparse

import pandas as pd

from callosum.framework.store import results

RATES = ("reached", "colliding", "stopped", "out_of_bounds", "oscillating", "thick_contact", "mean_steps")
FIELDS = ("mean_r2", "mean_r2_joints", "safe_share")


def table(study: str, db: str) -> pd.DataFrame:
    """One row per run: its last value of each rate, and its posture-field summary."""
    metrics = results.metrics(study, db=db)
    last = metrics.sort_values("step").groupby(["label", "name"]).value.last().unstack()
    out = last.reindex(columns=list(RATES))
    probes = results.probes(study, "posture-field", db=db)
    fields = probes[probes.name.isin(FIELDS)].groupby(["label", "name"]).value.first().unstack()
    return out.join(fields.reindex(columns=list(FIELDS)), how="left")


def run(args: argparse.Namespace) -> None:
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        for study in args.studies:
            print(f"{study}\n{table(study, args.db).round(4).to_string()}\n")

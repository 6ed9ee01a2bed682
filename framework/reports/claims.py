"""The dissertation's claims about its networks' units, decided against their controls.

``callosum report claims [STUDY] [--db URL] [--file F]`` reads the probe results of the
probe study (``studies/probes/probes.toml``: only the probe configs it names now, run by
today's code) and prints one row per criterion of each claim (:mod:`claim_list`: their
criteria, declared before the runs): the trained value on every seed, the claim's
verdict (*reproduced* when every criterion holds on every seed, *not reproduced* when on no
seed, else *mixed*), the same measure on the two control networks
(:mod:`callosum.framework.probes.nulls`: ``untrained``, ``shuffled``; the study's
``probe_nulls``) and the effect of training: trained − null, paired by seed, its mean and
a bootstrap 95 % interval over seeds (:func:`bootstrap_mean`; with three seeds a coarse
one). The claims table of docs/results/probes.md is this command's output.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from callosum.framework.components import NULLS
from callosum.framework.reports.beyond_claims import BEYOND, METRICS, STUDIES
from callosum.framework.reports.claim_list import CLAIMS, Claim, Measure, Pair, Criterion
from callosum.framework.store.db import DEFAULT_URL

if TYPE_CHECKING:
    from sqlalchemy import Engine

TRAINED = "trained"
BEYOND_COLUMNS = ["variant", "seed", "label", "probe", "name", "condition", "layer", "step", "value", "params"]
VARIANTS = (TRAINED, *NULLS)


def nulls_in(rows: pd.DataFrame) -> list[str]:
    """The probe nulls (``probe_nulls``) that :func:`study_rows`' ``rows`` hold, in order."""
    return [v for v in NULLS if (rows.variant == v).any()]


def bootstrap_mean(values: np.ndarray, n: int = 10_000, seed: int = 0) -> tuple[float, float, float]:
    """Mean of ``values`` (one per seed) and the 2.5 / 97.5 percentiles of the means of
    ``n`` resamples with replacement (fixed generator: the same interval every time)."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if not len(values):
        return (float("nan"),) * 3
    means = np.random.default_rng(seed).choice(values, (n, len(values))).mean(1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(values.mean()), float(lo), float(hi)


def verdict(holds: Sequence[bool | None]) -> str:
    """Per seed, did every criterion hold (None: a criterion had no value on that seed,
    e.g. no trial qualified)? Over the decided seeds: all reproduced, none not
    reproduced, else mixed; no decided seed: undecided."""
    decided = [h for h in holds if h is not None]
    if not decided:
        return "undecided"
    word = "reproduced" if all(decided) else "not reproduced" if not any(decided) else "mixed"
    return (
        word if len(decided) == len(holds) else f"{word} ({len(holds) - len(decided)} of {len(holds)} seeds undecided)"
    )


def study_configs(study_file: Path) -> pd.DataFrame:
    """Each (run, probe config) the study file names now, by today's code (the key hashes
    the config and the code), with the run's ``seed``, the config's ``variant`` (trained,
    or the null it runs on) and its ``params`` (JSON)."""
    from callosum.framework.probes import probe_key
    from callosum.framework.study import load_study

    study = load_study(study_file)
    return pd.DataFrame(
        [
            (spec.key, probe_key(ref.name, ref.params, ref.code), spec.seed, ref.params.get("null") or TRAINED,
             json.dumps(ref.params, sort_keys=True))
            for spec in study.runs
            for ref in spec.probes
        ],
        columns=["run", "probe_key", "seed", "variant", "params"],
    ).drop_duplicates(["run", "probe_key"])  # fmt: skip


def recorded_configs(study: str, db: str | Engine) -> pd.DataFrame:
    """:func:`study_configs` as the database recorded them, for a study without its file
    here (the reference bundle ships only the configs its study file named): each
    finished probe config on the study's runs, the run's seed, the config's null."""
    from callosum.framework.probes.store import probe_runs
    from callosum.framework.store import results
    from callosum.framework.store.reading import engine_for

    seeds = results.runs(study, db=db).set_index("run")["seed"]
    with engine_for(db) as engine:
        done = probe_runs(engine, list(seeds.index))
    done = done[done["status"] == "finished"]
    params = [json.loads(c) for c in done["config"]]
    return pd.DataFrame(
        {
            "run": done["run"].to_numpy(),
            "probe_key": done["probe_key"].to_numpy(),
            "seed": done["run"].map(seeds).astype(int).to_numpy(),
            "variant": [p.get("null") or TRAINED for p in params],
            "params": [json.dumps(p, sort_keys=True) for p in params],
        }
    )


def current(rows: pd.DataFrame, configs: pd.DataFrame | Path) -> pd.DataFrame:
    """Only the rows of these configs (:func:`study_configs`, or a study file's), each
    marked with its run's ``seed``, its ``variant`` and its ``params``: rows of an older
    config or code are left out."""
    configs = study_configs(configs) if isinstance(configs, Path) else configs
    kept = rows.merge(configs, on=["run", "probe_key"], how="inner", sort=False)
    strings = [c for c in ("label", "probe", "name", "condition", "layer", "variant", "params") if c in kept]
    return kept.astype({c: "category" for c in strings})  # fast selections below


def per_seed(measure: Measure | Pair, parts: dict[tuple, pd.DataFrame], variant: str) -> dict[int, float]:
    """The measure on each seed's rows of ``variant`` (``parts``: rows by variant, seed,
    label and probe; a pair's two measures each from its own run's rows)."""
    seeds = sorted({key[1] for key in parts if key[0] == variant})
    empty = next(iter(parts.values())).iloc[:0] if parts else pd.DataFrame()

    def value(m: Measure | Pair, seed: int) -> float:
        if isinstance(m, Pair):
            return m.combine(value(m.a, seed), value(m.b, seed))
        return m.value(parts.get((variant, seed, m.run, m.probe), empty))

    return {int(s): value(measure, s) for s in seeds}


def _seeds(values: dict[int, float]) -> str:
    return " / ".join(f"{v:.3g}" for _, v in sorted(values.items())) or "—"


def _effect(trained: dict[int, float], null: dict[int, float]) -> str:
    paired = np.array([trained[s] - null[s] for s in trained if s in null])
    mean, lo, hi = bootstrap_mean(paired)
    return "—" if not np.isfinite(mean) else f"{mean:+.3g} [{lo:+.3g}, {hi:+.3g}]"


def seed_holds(tested: list[tuple[Criterion, float]]) -> bool | None:
    """Whether every criterion holds on a seed's values (None if one has no value)."""
    return None if any(not np.isfinite(v) for _, v in tested) else all(t.holds(v) for t, v in tested)


def split(rows: pd.DataFrame) -> dict[tuple, pd.DataFrame]:
    """Rows by (variant, seed, label, probe): what a measure reads."""
    keys = ["variant", "seed", "label", "probe"]
    return {key: part for key, part in rows.groupby(keys, observed=True, sort=False)} if len(rows) else {}


def claim_rows(claim: Claim, rows: pd.DataFrame | dict[tuple, pd.DataFrame]) -> list[dict[str, str]]:
    """One row per criterion of ``claim``; the claim's verdict over seeds on each, and
    on how many seeds the criterion itself holds."""
    parts = split(rows) if isinstance(rows, pd.DataFrame) else rows
    values = {test: {v: per_seed(test.measure, parts, v) for v in VARIANTS} for test in claim.criteria}
    seeds = sorted(set().union(*(values[t][TRAINED] for t in claim.criteria)))
    holds = [seed_holds([(t, values[t][TRAINED].get(s, np.nan)) for t in claim.criteria]) for s in seeds]
    out = []
    for test in claim.criteria:
        v = values[test]
        out.append(
            {
                "claim": claim.statement,
                "criterion": test.text,
                "trained (per seed)": _seeds(v[TRAINED]),
                "holds": f"{sum(test.holds(x) for x in v[TRAINED].values())}/{len(v[TRAINED])}",
                "verdict": verdict(holds),
                "untrained": _seeds(v["untrained"]),
                "shuffled": _seeds(v["shuffled"]),
                "trained − untrained [95 % CI]": _effect(v[TRAINED], v["untrained"]),
                "trained − shuffled [95 % CI]": _effect(v[TRAINED], v["shuffled"]),
            }
        )
    return out


def quantities(claims: Sequence[Claim]) -> set[str]:
    """The names of the rows the claims' measures read (a pair's two measures both)."""

    def read(m: Measure | Pair) -> set[str]:
        return read(m.a) | read(m.b) if isinstance(m, Pair) else {m.name}

    return set().union(*(read(test.measure) for claim in claims for test in claim.criteria))


def study_rows(study: str, db: str, study_file: Path | None = None, names: set[str] | None = None) -> pd.DataFrame:
    """A study's current probe rows (:func:`current`), from the probe configs of
    ``study_file`` (default ``studies/**/STUDY.toml`` when it exists, else every finished
    config the database recorded: :func:`recorded_configs`). ``names``: only the rows of
    these quantities (most rows are per-unit values no claim reads), and one empty row
    (name "", value NaN) for a probe run that wrote rows of others alone, so that its
    seed still counts (:func:`per_seed`), as with every row read."""
    from callosum.framework.store import results
    from callosum.framework.study.names import study_file as found

    study_file = study_file or found(study)
    configs = study_configs(study_file) if study_file is not None else recorded_configs(study, db)
    keys = set(configs["probe_key"])
    rows = results.probes(study, db=db, keys=keys, names=names)
    return current(rows if names is None else _with_every_probe_run(rows, study, db, keys), configs)


def _with_every_probe_run(rows: pd.DataFrame, study: str, db: str, keys: set[str]) -> pd.DataFrame:
    """``rows`` and a blank row for each probe run that wrote rows but none of these."""
    from callosum.framework.store import results
    from callosum.framework.store.probe_results import probed
    from callosum.framework.store.reading import engine_for

    labels = results.runs(study, db=db)[["run", "label"]]
    with engine_for(db) as engine:
        seen = probed(engine, list(labels["run"]), keys)
    return with_blank_rows(rows, labels.assign(study=study), seen)


def with_blank_rows(rows: pd.DataFrame, labels: pd.DataFrame, seen: pd.DataFrame) -> pd.DataFrame:
    """``rows`` (a study's probe rows, some quantities only) and one blank row (name "",
    value NaN) for each probe run of ``seen`` (:func:`~callosum.framework.store.probe_results.probed`)
    that has none among them; ``labels``: each run's ``study`` and ``label``."""
    shown = set(zip(rows["run"], rows["probe_key"]))
    empty = seen[[pair not in shown for pair in zip(seen["run"], seen["probe_key"])]]
    if not len(empty):
        return rows
    blank = empty.merge(labels, on="run", how="left").assign(
        unit=-1, layer="", side="", condition="", step=0, name="", value=np.nan
    )
    return pd.concat([rows, blank[list(rows.columns)]], ignore_index=True)


def beyond_rows(db: str) -> pd.DataFrame:
    """The rows the beyond claims read (:mod:`beyond_claims`): each study's run metrics
    (probe ``metrics``) and current probe rows, labelled ``"STUDY: LABEL"``; a study the
    database lacks adds none (its claims are undecided)."""
    from callosum.framework.store import results

    frames = []
    for study in STUDIES:
        try:
            metrics = results.metrics(study, db=db)
            probes = study_rows(study, db, names=quantities(BEYOND))
        except KeyError:  # no such study in this database
            continue
        metrics = metrics.assign(probe=METRICS, variant=TRAINED, condition="", layer="", params="{}")
        for frame in (metrics, probes):
            if len(frame):
                frames.append(frame.assign(label=study + ": " + frame["label"].astype(str))[BEYOND_COLUMNS])
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=BEYOND_COLUMNS)


def claims_table(study: str = "probes", db: str = DEFAULT_URL, study_file: Path | None = None) -> pd.DataFrame:
    """One row per criterion of each claim: the dissertation's on ``study``'s probe rows
    (:func:`study_rows`), the Discussion's conjectures on the beyond studies' rows."""
    parts, beyond = split(study_rows(study, db, study_file, quantities(CLAIMS))), split(beyond_rows(db))
    return pd.DataFrame(
        [row for claim in CLAIMS for row in claim_rows(claim, parts)]
        + [row for claim in BEYOND for row in claim_rows(claim, beyond)]
    )


def run(args: argparse.Namespace) -> None:
    table = claims_table(args.study, args.db, args.file)
    print("| " + " | ".join(table.columns) + " |")
    print("|" + "---|" * len(table.columns))
    for _, row in table.iterrows():
        print("| " + " | ".join(str(v) for v in row) + " |")


__all__ = ["BEYOND", "CLAIMS", "Claim", "Measure", "Pair", "Criterion", "bootstrap_mean", "claims_table", "verdict"]

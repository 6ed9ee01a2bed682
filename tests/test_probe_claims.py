"""The claims report: measures from probe rows, declared tests, verdicts over seeds, the
nulls and the bootstrap interval of the effect, each on rows whose answer is known."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from callosum.framework.reports import claims
from callosum.framework.reports.claim_list import FF_P2P, FIG16, FIG19, Claim, Measure, Pair, Criterion


def frame(rows: list[tuple]) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=["label", "probe", "name", "condition", "layer", "step", "value"])


def test_measures_select_and_reduce_probe_rows():
    rows = frame(
        [
            (FIG16, "lesion", "reached", "left->right", "", 0, 0.9),
            (FIG16, "lesion", "reached", "left->right", "", 2, 0.05),
            (FIG16, "lesion", "reached", "left->right", "", 1, 0.4),
            (FIG16, "lesion", "reached", "right->left", "", 2, 0.7),
            (FF_P2P, "bimanual", "count", "exclusively-bilateral", "h1", 0, 2.0),
            (FF_P2P, "bimanual", "count", "exclusively-bilateral", "h2", 0, 1.0),
            (FF_P2P, "time-course", "before", "last danger", "h2", 0, 0.8),
            (FF_P2P, "time-course", "after", "last danger", "h2", 0, 0.2),
        ]
    )
    assert Measure("x", FIG16, "lesion", "reached", "left->right", how="last").value(rows) == 0.05
    assert Measure("x", FIG16, "lesion", "reached", "left->right", how="first").value(rows) == 0.9
    assert Measure("x", FF_P2P, "bimanual", "count", "exclusively-bilateral", how="sum").value(rows) == 3.0
    assert math.isnan(Measure("x", FIG19, "lesion", "reached").value(rows))
    before = Measure("b", FF_P2P, "time-course", "before", "last danger", "h2")
    after = Measure("a", FF_P2P, "time-course", "after", "last danger", "h2")
    assert math.isclose(Pair("fall", before, after, "fall").value(rows), 0.75)  # (0.8 − 0.2) / 0.8
    assert math.isclose(Pair("gain", before, after).value(rows), 0.6)


def test_criteria_compare_and_never_pass_nan():
    m = Measure("r", FF_P2P, "p", "n")
    assert Criterion(m, ">=", 0.5).holds(0.5) and not Criterion(m, ">=", 0.5).holds(0.49)
    assert Criterion(m, "<=", 0.0).holds(0.0) and not Criterion(m, "<=", 0.0).holds(1.0)
    assert Criterion(m, "|x|<=", 0.2).holds(-0.19) and not Criterion(m, "|x|<=", 0.2).holds(-0.3)
    assert not any(Criterion(m, op, 0.0).holds(float("nan")) for op in (">=", "<=", "|x|<="))
    assert Criterion(m, "|x|<=", 0.2).text == "|r| <= 0.2"


def test_verdicts_over_seeds():
    assert claims.verdict([True, True, True]) == "reproduced"
    assert claims.verdict([False, False]) == "not reproduced"
    assert claims.verdict([True, False, True]) == "mixed"
    assert claims.verdict([None, None]) == "undecided"  # no seed had a value
    assert claims.verdict([True, None]) == "reproduced (1 of 2 seeds undecided)"


def test_bootstrap_of_known_samples():
    mean, lo, hi = claims.bootstrap_mean(np.array([2.0, 2.0, 2.0]))
    assert (mean, lo, hi) == (2.0, 2.0, 2.0)  # no spread, no interval
    mean, lo, hi = claims.bootstrap_mean(np.array([0.0, 1.0]), n=20_000)
    # resampled means of two values are 0, ½, 1 with probabilities ¼, ½, ¼
    assert mean == 0.5 and lo == 0.0 and hi == 1.0
    normal = np.random.default_rng(1).normal(3.0, 1.0, 400)
    mean, lo, hi = claims.bootstrap_mean(normal)
    assert abs((hi - lo) - 2 * 1.96 / 20) < 0.03 and lo < 3.0 < hi  # ≈ mean ± 1.96 σ/√n
    assert claims.bootstrap_mean(np.array([np.nan]))[0] != claims.bootstrap_mean(np.array([np.nan]))[0]


def seeded(values: dict[tuple[str, int], float]) -> pd.DataFrame:
    """Rows of one measure (FF bimanual mean_r2) per (variant, seed)."""
    rows = [(FF_P2P, "bimanual", "mean_r2", "", "", 0, v, variant, seed) for (variant, seed), v in values.items()]
    columns = ["label", "probe", "name", "condition", "layer", "step", "value", "variant", "seed"]
    return pd.DataFrame(rows, columns=columns)


def test_a_claim_row_shows_seeds_nulls_effect_and_verdict():
    claim = Claim("weighted sums", (Criterion(Measure("FF mean R²", FF_P2P, "bimanual", "mean_r2"), ">=", 0.8),))
    rows = seeded(
        {("trained", 0): 0.9, ("trained", 1): 0.85, ("trained", 2): 0.95}
        | {("untrained", s): 0.5 for s in range(3)}
        | {("shuffled", s): 0.9 for s in range(3)}
    )
    (row,) = claims.claim_rows(claim, rows)
    assert row["trained (per seed)"] == "0.9 / 0.85 / 0.95" and row["verdict"] == "reproduced"
    assert row["untrained"] == "0.5 / 0.5 / 0.5"
    assert row["trained − untrained [95 % CI]"].startswith("+0.4 [")
    assert row["trained − shuffled [95 % CI]"].endswith("[-0.05, +0.05]")  # mean ≈ 0 (float sums)
    mixed = rows.assign(value=np.where((rows["variant"] == "trained") & (rows["seed"] == 1), 0.7, rows["value"]))
    assert claims.claim_rows(claim, mixed)[0]["verdict"] == "mixed"
    none = seeded({("trained", 0): 0.1})
    only = claims.claim_rows(claim, none)[0]
    assert (
        only["verdict"] == "not reproduced"
        and only["untrained"] == "—"
        and only["trained − untrained [95 % CI]"] == "—"
    )


def test_claims_table_has_a_row_per_criterion(monkeypatch):
    """Without its study file here, the configs are those the database recorded."""
    from callosum.framework.store import results

    rows = frame([(FF_P2P, "bimanual", "mean_r2", "", "", 0, 0.93)]).assign(run="r", probe_key="k")
    configs = pd.DataFrame({"run": ["r"], "probe_key": ["k"], "seed": [0], "variant": ["trained"], "params": ["{}"]})
    monkeypatch.setattr(results, "probes", lambda study, db=None, keys=None, names=None: rows.assign(study=study))
    monkeypatch.setattr(claims, "recorded_configs", lambda study, db: configs)
    monkeypatch.setattr(claims, "_with_every_probe_run", lambda rows, study, db, keys: rows)
    monkeypatch.setattr(results, "metrics", lambda study, db=None: (_ for _ in ()).throw(KeyError(study)))
    table = claims.claims_table("no-such-study-file", "sqlite://")
    assert len(table) == sum(len(c.criteria) for c in claims.CLAIMS + claims.BEYOND)
    assert set(table[table["claim"].str.startswith("(beyond, §")]["verdict"]) == {"undecided"}  # no beyond study
    weighted = table[table["claim"].str.startswith("bilateral responses")]
    assert weighted["trained (per seed)"].tolist() == ["0.93", "nan"]
    assert weighted["verdict"].tolist() == ["undecided"] * 2  # Fig. 16's criterion has no value


def test_the_study_files_current_probe_configs_count_with_seed_and_variant(tmp_path):
    """Rows of a config (or code) the study file no longer names are left out; each row
    is marked with its run's seed and the network it ran on."""
    from callosum.framework.probes import probe_key
    from callosum.framework.study import load_study

    path = tmp_path / "s.toml"
    path.write_text(
        'name = "s"\n[sweep]\nseed = [4, 5]\n[defaults]\nbody = { name = "two-arm-planar" }\nplanner = { name = "nf1" }\n'
        'task = { name = "posture-to-posture" }\narchitecture = { name = "feedforward" }\n'
        'probe_nulls = ["shuffled"]\n[[runs]]\nlabel = "ff"\nprobes = [{ name = "time-course", n = 10 }]\n'
    )
    a, b = load_study(path).runs
    trained, null = (probe_key(r.name, r.params, r.code) for r in a.probes)
    rows = frame([("ff", "time-course", "change", "last danger", "h2", 0, v) for v in (1.0, 2.0, 3.0, 4.0)])
    rows = rows.assign(run=[a.key, a.key, b.key, "other"], probe_key=[trained, "old", null, trained])
    kept = claims.current(rows, path)
    assert kept["value"].tolist() == [1.0, 3.0]
    assert kept["seed"].tolist() == [4, 5] and kept["variant"].tolist() == ["trained", "shuffled"]


def test_a_measure_can_name_its_probe_config():
    """The same lesion rows under two cuts: each measure reads only its own config's."""
    rows = frame([(FIG16, "lesion", "folded", "a+b", "", 1, v) for v in (0.9, 0.1)])
    rows = rows.assign(params=['{"cut": "zero", "n": 5}', '{"cut": "rest", "n": 5}'])
    zero = Measure("z", FIG16, "lesion", "folded", "a+b", config=(("cut", "zero"),))
    rest = Measure("r", FIG16, "lesion", "folded", "a+b", config=(("cut", "rest"),))
    assert (zero.value(rows), rest.value(rows)) == (0.9, 0.1)
    assert math.isnan(Measure("m", FIG16, "lesion", "folded", "a+b", config=(("cut", "mean"),)).value(rows))


def test_a_beyond_claim_compares_two_runs_of_a_study(monkeypatch):
    """The subcortical-route claim: the commissure cut may lose at most half of the intact
    net's reaches, and cutting the route too must lose at least half of what is left."""
    from callosum.framework.reports.beyond_claims import BEYOND
    from callosum.framework.store import results

    reached = {"intact": (0.9, 0.8), "commissure cut": (0.6, 0.2), "both cut": (0.2, 0.1)}  # seeds 0, 1
    metrics = pd.DataFrame(
        [(f"subcortical k=2, {cut}", s, "reached", 0, v[s]) for cut, v in reached.items() for s in (0, 1)],
        columns=["label", "seed", "name", "step", "value"],
    )

    def metrics_of(study, db=None):
        if study != "commissurotomy":
            raise KeyError(study)
        return metrics

    monkeypatch.setattr(results, "metrics", metrics_of)
    monkeypatch.setattr(claims, "study_rows", lambda study, db, study_file=None, names=None: pd.DataFrame())
    claim = next(c for c in BEYOND if "route of 2 units keeps" in c.statement)
    kept, routed = claims.claim_rows(claim, claims.beyond_rows("sqlite://"))
    assert kept["trained (per seed)"] == "0.333 / 0.75" and kept["holds"] == "1/2"  # lost (0.9-0.6)/0.9, (0.8-0.2)/0.8
    assert routed["trained (per seed)"] == "0.667 / 0.5" and routed["holds"] == "2/2"
    assert kept["verdict"] == "mixed" and kept["untrained"] == "—"  # no nulls: the lesion is the control


def test_the_claims_read_only_their_quantities_yet_every_probed_seed_counts(tmp_path):
    """Rows are read by the names the measures use (a pair's two measures both), and a
    probe run that wrote only other quantities still counts its seed, as when every
    row was read: the seed's value is NaN, not missing, so the verdict stays undecided."""
    from datetime import datetime, timezone

    from sqlalchemy import create_engine

    from callosum.framework.probes.store import record_probe
    from callosum.framework.store.probe_results import probe_frame, probed

    pair = Pair("p", Measure("a", FIG16, "time-course", "before"), Measure("b", FIG16, "time-course", "after"))
    claim = Claim("c", (Criterion(pair, ">=", 0.0), Criterion(Measure("m", FF_P2P, "bimanual", "mean_r2"), ">=", 0.5)))
    assert claims.quantities([claim]) == {"before", "after", "mean_r2"}

    engine = create_engine(f"sqlite:///{tmp_path / 'r.db'}")
    now = datetime.now(timezone.utc)

    def probe(run: str, key: str, names: list[str], error: str | None = None) -> None:
        n = len(names)  # values 0.9, 1.9, …
        columns = {"unit": np.arange(n), "layer": [""] * n, "side": [""] * n, "condition": [""] * n}
        columns |= {"step": np.zeros(n, int), "name": np.array(names), "value": np.arange(n) + 0.9}
        record_probe(engine, run, "bimanual", key, {}, columns=columns, artifacts=[], error=error,
                     started_at=now, finished_at=now)  # fmt: skip

    probe("r0", "k0", ["mean_r2", "r2", "r2"])
    probe("r1", "k1", ["r2", "r2"])  # wrote rows, none a claim reads
    probe("r1", "k2", [])  # finished, wrote nothing
    probe("r2", "k3", ["mean_r2"], error="boom")  # failed
    read = probe_frame(engine, ["r0", "r1", "r2"], names={"mean_r2"})
    assert read[["run", "name", "value"]].values.tolist() == [["r0", "mean_r2", 0.9]]
    assert probed(engine, ["r0", "r1", "r2"]).values.tolist() == [["r0", "bimanual", "k0"], ["r1", "bimanual", "k1"]]
    assert len(probe_frame(engine, ["r0", "r1"])) == 5  # no names: every row

    rows = read.assign(study="s", label=FF_P2P)[["study", "run", "label", *read.columns[1:]]]
    labels = pd.DataFrame({"run": ["r0", "r1"], "study": "s", "label": [FF_P2P, FF_P2P]})
    with_blank = claims.with_blank_rows(rows, labels, probed(engine, ["r0", "r1"]))
    assert with_blank[["study", "run", "name"]].values.tolist() == [["s", "r0", "mean_r2"], ["s", "r1", ""]]
    configs = pd.DataFrame(
        {
            "run": ["r0", "r1"],
            "probe_key": ["k0", "k1"],
            "seed": [0, 1],
            "variant": ["trained"] * 2,
            "params": ["{}"] * 2,
        }
    )
    row = claims.claim_rows(claim, claims.current(with_blank, configs))[1]
    assert row["trained (per seed)"] == "0.9 / nan" and row["holds"] == "1/2"
    assert row["verdict"] == "undecided"  # the Fig. 16 pair has no rows: no seed decides both criteria
    without = claims.claim_rows(claim, claims.current(rows, configs))[1]
    assert without["trained (per seed)"] == "0.9"  # the seed would vanish without its blank row

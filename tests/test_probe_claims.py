"""The claims table reads its numbers from probe rows, by label, probe, name, condition."""

from __future__ import annotations

import math

import pandas as pd

from callosum.framework.reports import claims


def frame(rows: list[tuple]) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=["label", "probe", "name", "condition", "layer", "step", "value"])


def test_measures_select_and_reduce_probe_rows():
    rows = frame(
        [
            (claims.FIG16, "lesion", "reached", "left->right", "", 0, 0.9),
            (claims.FIG16, "lesion", "reached", "left->right", "", 2, 0.05),
            (claims.FIG16, "lesion", "reached", "left->right", "", 1, 0.4),
            (claims.FIG16, "lesion", "reached", "right->left", "", 2, 0.7),
            (claims.FF_P2P, "bimanual", "count", "exclusively-bilateral", "h1", 0, 2.0),
            (claims.FF_P2P, "bimanual", "count", "exclusively-bilateral", "h2", 0, 1.0),
            (claims.FF_P2P, "time-course", "change", "last danger", "h2", 0, -0.4),
            (claims.FF_P2P, "time-course", "change", "last danger", "h1", 0, 0.1),
        ]
    )
    M = claims.Measure
    assert M("x", claims.FIG16, "lesion", "reached", "left->right", how="last").value(rows) == 0.05
    assert M("x", claims.FIG16, "lesion", "reached", "left->right", how="first").value(rows) == 0.9
    assert M("x", claims.FF_P2P, "bimanual", "count", "exclusively-bilateral", how="sum").value(rows) == 3.0
    assert M("x", claims.FF_P2P, "time-course", "change", "last danger", "h2").value(rows) == -0.4
    assert math.isnan(M("x", claims.FIG19, "lesion", "reached").value(rows))


def test_claims_table_has_a_row_per_claim(monkeypatch):
    from callosum.framework.store import results

    rows = frame([(claims.FF_P2P, "bimanual", "mean_r2", "", "", 0, 0.93)]).assign(run="r", probe_key="k")
    monkeypatch.setattr(results, "probes", lambda study, db=None: rows.assign(study=study))
    table = claims.claims_table("no-such-study-file", "sqlite://")
    assert len(table) == len(claims.CLAIMS)
    weighted = table[table["dissertation says"].str.startswith("bilateral responses")].iloc[0]
    assert (
        "FF mean R² = 0.93" in weighted["callosum measures"]
        and "Fig. 16 mean R² = nan" in weighted["callosum measures"]
    )


def test_only_the_latest_config_of_a_probe_on_a_run_counts():
    """A probe rerun under a new key (changed code or config) replaces its old rows."""
    rows = frame(
        [
            (claims.FIG16, "fixed-points", "n_stable", "withheld", "", 0, 13.0),
            (claims.FIG16, "fixed-points", "n_stable", "withheld", "", 0, 1.0),
            (claims.FIG16, "lesion", "reached", "left->right", "", 0, 0.5),
        ]
    ).assign(run=["a", "a", "a"], probe_key=["old", "new", "other"])
    kept = claims.latest(rows)
    assert kept["value"].tolist() == [1.0, 0.5]
    assert claims.Measure("x", claims.FIG16, "fixed-points", "n_stable", "withheld").value(kept) == 1.0


def test_the_study_files_current_probe_configs_count(tmp_path):
    """Rows of a config (or code) the study file no longer names are left out."""
    from callosum.framework.probes import probe_key
    from callosum.framework.study import load_study

    path = tmp_path / "s.toml"
    path.write_text(
        'name = "s"\n[defaults]\nbody = { name = "two-arm-planar" }\nplanner = { name = "nf1" }\n'
        'task = { name = "posture-to-posture" }\narchitecture = { name = "feedforward" }\n'
        '[[runs]]\nlabel = "ff"\nprobes = [{ name = "time-course", n = 10 }]\n'
    )
    spec = load_study(path).runs[0]
    ref = spec.probes[0]
    now = probe_key(ref.name, ref.params, ref.code)
    rows = frame([("ff", "time-course", "change", "last danger", "h2", 0, v) for v in (1.0, 2.0, 3.0)])
    rows = rows.assign(run=[spec.key, spec.key, "other"], probe_key=[now, "old", now])
    assert claims.current(rows, path)["value"].tolist() == [1.0]

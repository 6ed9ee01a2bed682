"""Frames that behave in pandas: hashable list params, one run column, curves apart."""

from __future__ import annotations

from pydantic import Field

from callosum.framework.store import results
from callosum.framework.components import Component, ComponentConfig
from callosum.framework.store.db import RunResult, connect, record_run
from callosum.framework.plugins import Registry
from callosum.framework.study import parse_study
from test_results import T0, T1, EmptyConfig


class NetConfig(ComponentConfig):
    hidden: tuple[int, ...] = Field((16, 16))


STUDY = """
name = "nets"
[defaults]
body = { name = "arm" }
task = { name = "reach" }
planner = { name = "p" }
[[runs]]
label = "small"
architecture = { name = "net", hidden = [8, 8] }
[[runs]]
label = "wide"
architecture = { name = "net", hidden = [32, 32] }
[[runs]]
label = "wide"
seed = 1
architecture = { name = "net", hidden = [32, 32] }
"""


def make_db(tmp_path) -> tuple[str, list]:
    reg = Registry()
    for kind, name, config in [
        ("body", "arm", EmptyConfig),
        ("task", "reach", EmptyConfig),
        ("planner", "p", EmptyConfig),
        ("architecture", "net", NetConfig),
        ("executor", "local", EmptyConfig),
    ]:
        reg.add(kind, Component(name, lambda cfg: cfg, config, "a fake"), "tests")
    study = parse_study(STUDY, "nets.toml", reg)
    url = f"sqlite:///{tmp_path / 'results.db'}"
    engine = connect(url)
    for i, spec in enumerate(study.runs):
        curve = [
            (name, e, 1.0 / (e + 1) + off) for e in range(3) for name, off in (("train_loss", 0), ("val_loss", 0.5))
        ]
        metrics = [("reached", 0, 0.5 + 0.1 * i), ("epochs", 0, 3.0), *curve]
        record_run(engine, study, spec, result=RunResult(metrics), error=None, started_at=T0, finished_at=T1)
    engine.dispose()
    return url, study.runs


def test_list_params_are_tuples_that_group(tmp_path) -> None:
    url, specs = make_db(tmp_path)
    frame = results.runs("nets", url)
    assert frame["architecture.hidden"].tolist() == [(8, 8), (32, 32), (32, 32)]
    assert frame.groupby("architecture.hidden").size().to_dict() == {(8, 8): 1, (32, 32): 2}
    tidy = results.metrics("nets", url)
    assert tidy.drop_duplicates("architecture.hidden").shape[0] == 2  # hashable: no TypeError
    assert results.summary("nets", url)["architecture.hidden"].tolist() == [(8, 8), (32, 32), (32, 32)]


def test_every_reader_names_the_run_column_run(tmp_path) -> None:
    url, specs = make_db(tmp_path)
    keys = [s.key for s in specs]
    for frame in (
        results.runs("nets", url),
        results.metrics("nets", url),
        results.summary("nets", url),
        results.curves("nets", url),
    ):
        assert "run" in frame.columns and "key" not in frame.columns
        assert list(dict.fromkeys(frame["run"])) == keys


def test_curves_have_their_own_reader_and_leave_outcomes_alone(tmp_path) -> None:
    url, specs = make_db(tmp_path)
    c = results.curves("nets", url)
    assert list(c.columns) == ["study", "run", "label", "seed", "epoch", "train_loss", "val_loss"]
    first = c[c["run"] == specs[0].key]
    assert first["epoch"].tolist() == [0, 1, 2] and first["train_loss"].tolist() == [1.0, 0.5, 1 / 3]
    assert first["val_loss"].tolist() == [1.5, 1.0, 1 / 3 + 0.5] and c["seed"].tolist()[-1] == 1
    summary = results.summary("nets", url)
    assert "train_loss" not in summary.columns and {"reached", "epochs"} <= set(summary.columns)
    stats = results.grouped("nets", url)
    assert set(stats["metric"]) == {"reached", "epochs"}
    wide = stats[(stats["label"] == "wide") & (stats["metric"] == "reached")]
    assert wide["n"].item() == 2 and abs(wide["mean"].item() - 0.65) < 1e-12
    assert set(results.metrics("nets", url)["name"]) >= {"train_loss", "val_loss"}  # still in the tidy frame


def test_the_readers_are_one_import_away() -> None:
    """`callosum.runs/metrics/probe_results` are the store's readers, on any database."""
    import subprocess
    import sys

    import callosum
    from callosum.framework.store import results

    assert callosum.runs is results.runs and callosum.metrics is results.metrics
    assert callosum.probe_results is results.probes
    light = "import sys, callosum; print(sorted(m for m in ('torch', 'pandas', 'sqlalchemy') if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", light], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"  # `import callosum` stays light

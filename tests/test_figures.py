"""Figures: ``callosum plot RUN|STUDY KIND --out F.png`` for every KIND on a tiny study, its
one-line errors, and the trajectories figure a network run records as an artifact."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.store import results

STUDY = """\
name = "fig"
seed = 4

[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
evaluation = { n = 24, record = 3 }

[[runs]]
label = "visual nf1"
task = { name = "visual-target", targets = "one-or-two" }

[[runs]]
label = "ff"
architecture = { name = "feedforward" }
training = { trajectories = 120, epochs = 2, patience = 2 }
probes = [{ name = "lesion", blocks = ["h1->out"], fractions = [0.0, 1.0], n = 10 }]

[reference."ff"]
reached = 0.975
colliding = 0.0178
"""
PNG = b"\x89PNG\r\n\x1a\n"


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> dict:
    """The tiny study, run once for every test here: a planner run with absent targets
    and a feedforward run with learning curves and a probe figure."""
    root = tmp_path_factory.mktemp("figures")
    (root / "fig.toml").write_text(STUDY)
    db = f"sqlite:///{root / 'results.db'}"
    done = invoke("run", str(root / "fig.toml"), "--db", db, "--artifacts", str(root / "runs"))
    assert done.exit_code == 0, done.output
    keys = dict(zip(results.runs("fig", db)["label"], results.runs("fig", db)["run"]))
    return {"root": root, "db": db, "planner": keys["visual nf1"], "net": keys["ff"]}


def _png(path: Path) -> np.ndarray:
    from matplotlib.image import imread

    assert path.is_file() and path.read_bytes()[:8] == PNG
    image = imread(str(path))
    assert image.shape[0] > 50 and image.shape[1] > 50
    assert np.ptp(image[..., :3]) > 0  # something is drawn
    return image


@pytest.mark.parametrize(
    "kind, target",
    [
        ("trajectories", "fig"),
        ("trajectories", "net"),
        ("trajectories", "planner"),
        ("outcomes", "fig"),
        ("outcomes", "net"),
        ("curves", "fig"),
        ("curves", "net"),
        ("cmap", "fig"),
        ("cmap", "planner"),
        ("probes", "fig"),
        ("probes", "net"),
    ],
)
def test_every_kind_makes_a_png(study, kind, target):
    name = "fig" if target == "fig" else study[target][:8]
    out = study["root"] / f"{target}-{kind}.png"
    done = invoke("plot", name, kind, "--out", str(out), "--db", study["db"])
    assert done.exit_code == 0, done.output
    assert str(out) in done.output
    _png(out)


def test_other_formats_by_suffix(study):
    out = study["root"] / "outcomes.svg"
    assert invoke("plot", "fig", "outcomes", "--out", str(out), "--db", study["db"]).exit_code == 0
    assert out.read_text().lstrip().startswith("<?xml")


@pytest.mark.parametrize(
    "args, message",
    [
        (["fig", "histogram"], "unknown figure kind 'histogram'; kinds: trajectories, outcomes, curves, cmap, probes"),
        (["nosuch", "outcomes"], "no study or run 'nosuch' in "),
        (["PLANNER", "curves"], "no learning curves (no network was trained)"),
        (["PLANNER", "probes"], "no probe figures"),
        (["fig", "cmap", "--out", "x.jpg"], "--out x.jpg: give a .png, .pdf, .svg file"),
    ],
)
def test_bad_requests_are_one_line_exit_2(study, args, message, tmp_path):
    args = [study["planner"][:8] if a == "PLANNER" else a for a in args]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "f.png")]
    done = invoke("plot", *args, "--db", study["db"])
    assert done.exit_code == 2
    assert message in done.output
    assert len(done.output.strip().splitlines()) == 1 and "Traceback" not in done.output
    assert not (tmp_path / "f.png").exists()


def test_missing_database_is_one_line(tmp_path):
    done = invoke("plot", "fig", "outcomes", "--out", str(tmp_path / "f.png"), "--db", f"sqlite:///{tmp_path}/no.db")
    assert done.exit_code == 2 and len(done.output.strip().splitlines()) == 1


def test_network_run_records_its_trajectories_figure(study):
    (path,) = results.artifacts(study["net"], db=study["db"], name="trajectories")
    _png(path)
    assert results.artifact(study["net"], "trajectories", db=study["db"]) == path  # checksum recorded
    assert results.artifacts(study["planner"], db=study["db"], name="trajectories") == []  # planner runs: the .rrd


def test_redone_rollouts_are_the_recorded_ones(study):
    """`plot RUN trajectories` redoes the run's first rollouts exactly: the outcomes its
    recording logged."""
    from rerun.chunk import RrdReader

    from callosum.framework.figures.rollouts import redo

    for run in (study["planner"], study["net"]):
        sample = redo(run, study["db"], k=3)
        rrd = results.artifact(run, "rollouts", db=study["db"])
        logged = {
            c.entity_path: c.to_record_batch().to_pylist()[0]["TextDocument:text"][0]
            for c in RrdReader(rrd).stream()
            if c.entity_path.endswith("/outcome")
        }
        assert [logged[f"/rollouts/{i:03d}/outcome"] for i in range(3)] == [
            f"rollout {i}: {o} after {n} steps" for i, (o, n) in enumerate(zip(sample.outcomes, sample.lengths))
        ]

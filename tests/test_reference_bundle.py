"""The reference bundle (issue 34, item 3): `callosum publish` builds it from a results
database, and results, show, probe, evaluate, view and `callosum.load_network` read it
beside the user's own runs, each reference run marked; a study names reference runs as
its baselines. Every test reads a tiny bundle published here from a two-run study (a
feedforward net with a probe, and its planner), never the committed one (but the last
test checks that one, when there is one)."""

from __future__ import annotations

import lzma
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

import callosum
from callosum.framework import cli_results
from callosum.framework.cli import app
from callosum.framework.store import publish as P
from callosum.framework.store import results
from callosum.framework.store.bundle import MANIFEST

ROOT = Path(__file__).resolve().parents[1]

STUDY = """\
name = "tiny-ref"
description = "a net and its planner"
seed = 2
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
evaluation = { n = 8, record = 2, strict = false }
[[runs]]
label = "net"
architecture = { name = "feedforward", hidden = [6, 5] }
training = { trajectories = 60, epochs = 1, batch_size = 256 }
probes = [{ name = "lesion", blocks = ["h1->h2"], fractions = [0, 1] }]
[[runs]]
label = "planner"
"""

MINE = """\
name = "mine"
seed = 3
baselines = {baselines}
[defaults]
body = {{ name = "two-arm-planar" }}
task = {{ name = "posture-to-posture" }}
planner = {{ name = "nf1" }}
evaluation = {{ n = 8, record = 0, strict = false }}
[[runs]]
label = "my planner"
"""


@dataclass(frozen=True)
class Published:
    root: Path
    db: str
    bundle: Path
    net: str  # the network run's key
    planner: str
    output: str  # what publish printed


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


def said(result) -> str:
    """What a command printed, its lines as wrapped joined again."""
    return " ".join(result.output.split())


@pytest.fixture(scope="module")
def published(tmp_path_factory: pytest.TempPathFactory) -> Published:
    root = tmp_path_factory.mktemp("reference-source")
    (root / "tiny.toml").write_text(STUDY)
    db = f"sqlite:///{root / 'results.db'}"
    done = invoke("run", str(root / "tiny.toml"), "--db", db, "--artifacts", str(root / "runs"))
    assert done.exit_code == 0, done.output
    assert list((root / "runs").rglob("*.rrd")), "the study records rollouts, which publish must leave out"
    done = invoke("publish", "--db", db, "--studies", "tiny-ref", "--out", str(root / "bundle"))
    assert done.exit_code == 0, done.output
    keys = results.runs("tiny-ref", db).set_index("label")["run"]
    return Published(root, db, root / "bundle", keys["net"], keys["planner"], done.output)


@pytest.fixture
def reference(published: Published, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Published:
    """The bundle installed ($CALLOSUM_REFERENCE), and a fresh checkout as the working
    directory: no results.db of the user's yet."""
    monkeypatch.setenv("CALLOSUM_REFERENCE", str(published.bundle))
    monkeypatch.chdir(tmp_path)
    return published


def copied_bundle(published: Published, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A copy of the bundle to damage, installed instead of it."""
    folder = Path(shutil.copytree(published.bundle, tmp_path / "damaged"))
    monkeypatch.setenv("CALLOSUM_REFERENCE", str(folder))
    return folder


def test_publish_writes_weights_and_rows_with_checksums_and_no_recordings(published: Published) -> None:
    printed = " ".join(published.output.split())
    assert printed.startswith("published") and "1 study (tiny-ref), 2 runs, the weights of 1 network" in printed
    manifest = json.loads((published.bundle / MANIFEST).read_text())
    assert manifest["format"] == 2 and [s["name"] for s in manifest["studies"]] == ["tiny-ref"]
    assert manifest["studies"][0]["probe_rows"] > 0 and manifest["studies"][0]["networks"] == 1
    listed = {f["path"] for f in manifest["files"]}
    assert listed == {"results.db.xz", f"weights/{published.net}.pt"}
    files = {p.relative_to(published.bundle).as_posix() for p in published.bundle.rglob("*") if p.is_file()}
    assert files == listed | {"manifest.json", "README.md", "__init__.py"}  # no .rrd, .npz, .png, teacher set
    expanded = lzma.decompress((published.bundle / "results.db.xz").read_bytes())
    assert len(expanded) == manifest["database"]["bytes"]
    assert str(published.root).encode() not in expanded  # no machine path: the study file is recorded by name
    assert not [p for p in published.root.iterdir() if p.name.endswith(".tmp")]  # the build folder is gone


def test_a_fresh_checkout_shows_the_reference_rows_marked(reference: Published) -> None:
    table = invoke("results", "tiny-ref")
    assert table.exit_code == 0, table.output
    assert "net [reference]" in table.output and "planner [reference]" in table.output
    assert "[reference]: the runs of the reference bundle (published" in said(table)
    listed = invoke("results")
    assert listed.exit_code == 0 and "tiny-ref" in listed.output and "reference" in listed.output
    csv = invoke("results", "tiny-ref", "--csv")
    assert csv.exit_code == 0 and csv.output.splitlines()[0].endswith(",source") and ",reference" in csv.output
    assert invoke("results", "tiny-ref", "--no-reference").exit_code == 2  # your database only: none here
    report = invoke("report", "claims", "tiny-ref")  # a report reads the bundle too (no claim holds here)
    assert report.exit_code == 0 and "[reference]: tiny-ref from the reference bundle" in said(report), report.output


def test_a_users_study_shows_its_baselines_beside_its_own_runs(reference: Published, tmp_path: Path) -> None:
    (tmp_path / "mine.toml").write_text(MINE.format(baselines='["tiny-ref:net"]'))
    done = invoke("run", "mine.toml")
    assert done.exit_code == 0, done.output
    table = invoke("results", "mine")
    assert table.exit_code == 0, table.output
    assert "my planner" in table.output and "net [reference tiny-ref]" in table.output
    assert "planner [reference" not in table.output  # the baseline names one label
    assert "the baselines of study 'mine' (tiny-ref:net)" in said(table)
    alone = invoke("results", "mine", "--no-reference")
    assert alone.exit_code == 0 and "[reference" not in alone.output and "my planner" in alone.output
    listed = invoke("results")  # the user's study beside the reference ones
    assert "mine" in listed.output and "tiny-ref" in listed.output
    (tmp_path / "mine.toml").write_text(MINE.format(baselines='["tiny-ref"]'))  # a whole study
    both = invoke("results", "mine")
    assert "net [reference tiny-ref]" in both.output and "planner [reference tiny-ref]" in both.output


def test_baselines_are_checked_each_with_its_line(reference: Published, tmp_path: Path) -> None:
    (tmp_path / "mine.toml").write_text(MINE.format(baselines='["tiny-ref:", 3]'))
    form = invoke("validate", "mine.toml")
    assert form.exit_code == 2 and "mine.toml:3: baselines.0: expected STUDY or STUDY:LABEL" in form.output
    assert "mine.toml:3: baselines.1:" in form.output and "Traceback" not in form.output
    (tmp_path / "mine.toml").write_text(MINE.format(baselines='["tiny-ref:nope", "nosuch"]'))
    named = invoke("validate", "mine.toml")
    assert named.exit_code == 2, named.output
    assert "mine.toml:3: baselines.0: reference study 'tiny-ref' has no runs labelled 'nope'" in named.output
    assert "mine.toml:3: baselines.1: no reference study 'nosuch' (the bundle has: tiny-ref)" in named.output
    (tmp_path / "mine.toml").write_text(MINE.format(baselines='["tiny-ref:net"]'))
    assert invoke("validate", "mine.toml").exit_code == 0


def test_show_load_network_and_evaluate_read_a_reference_run(reference: Published, tmp_path: Path) -> None:
    shown = invoke("show", reference.net[:8])
    assert shown.exit_code == 0, shown.output
    lines = shown.output.splitlines()
    assert lines[0] == f"run       {reference.net}  [reference]" and lines[1].startswith(
        "source    the reference bundle"
    )
    assert "lesion" in shown.output  # the probe the bundle holds on it
    net = callosum.load_network(reference.net[:8])
    assert net.reference is True and net.run_key == reference.net and not net.training
    saved = torch.load(reference.bundle / "weights" / f"{reference.net}.pt", weights_only=True)["state"]
    for name, value in net.state_dict().items():
        torch.testing.assert_close(value, saved[name])
    np.savez(tmp_path / "p.npz", start=[[89.0, 87.0, 126.0, 99.0]], goal=[[72.0, 63.0, 155.0, 101.0]])
    done = invoke("evaluate", reference.net[:8], "--problems", "p.npz", "--out", "e.npz")
    assert done.exit_code == 0, done.output
    assert f"(run {reference.net[:8]} [reference])" in done.output and (tmp_path / "e.npz").is_file()


def test_a_reference_run_is_probed_into_the_users_database(reference: Published, tmp_path: Path) -> None:
    again = invoke("probe", reference.net[:8], "lesion", "--set", 'blocks=["h1->h2"]', "--set", "fractions=[0, 1]")
    assert again.exit_code == 0 and "[reference]: already done in the reference bundle" in said(again)
    assert not (tmp_path / "results.db").exists()
    done = invoke("probe", reference.net[:8], "lesion", "--set", 'blocks=["h1->h2"]', "--set", "fractions=[0, 0.5]")
    assert done.exit_code == 0, done.output
    assert (tmp_path / "results.db").is_file() and list(
        (tmp_path / "runs" / "reference" / reference.net).rglob("*.png")
    )
    shown = invoke("show", reference.net[:8])
    assert "probes run here, in sqlite:///results.db:" in said(shown)
    figure = invoke("plot", reference.net[:8], "probes", "--out", "probes.png")
    assert figure.exit_code == 0, figure.output
    assert (tmp_path / "probes.png").is_file()
    assert not list(reference.bundle.rglob("*.png"))  # nothing written into the bundle


def test_view_records_a_reference_runs_rollouts_again(reference: Published, monkeypatch: pytest.MonkeyPatch) -> None:
    opened: list[str] = []
    monkeypatch.setattr(cli_results.subprocess, "call", lambda argv, **_: opened.append(argv[-1]) or 0)
    done = invoke("view", reference.planner[:8], "--native")
    assert done.exit_code == 0, done.output
    assert len(opened) == 1 and opened[0].endswith(f"{reference.planner}.rrd") and Path(opened[0]).is_file()
    assert "a reference run (the bundle ships no recordings)" in said(done)


@pytest.mark.parametrize("damage", ["weights", "database", "manifest"])
def test_a_damaged_bundle_is_one_line_and_nothing_is_deleted(
    damage: str, published: Published, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = copied_bundle(published, tmp_path, monkeypatch)
    monkeypatch.chdir(tmp_path)
    if damage == "weights":
        target = folder / "weights" / f"{published.net}.pt"
        blob = bytearray(target.read_bytes())
        blob[len(blob) // 2] ^= 0x01
        target.write_bytes(bytes(blob))
        said = f"{target}: checksum mismatch"
    elif damage == "database":
        target = folder / "results.db.xz"
        target.unlink()
        said = f"{target}: missing from the reference bundle"
    else:
        target = folder / MANIFEST
        target.write_text("{ not json")
        said = f"{target}: not a readable manifest"
    before = sorted(p.name for p in folder.rglob("*"))
    for args in (["results", "tiny-ref"], ["show", published.net[:8]], ["results"]):
        done = invoke(*args)
        assert done.exit_code == 2, (args, done.output)
        assert done.output.strip().splitlines() == [done.output.strip()] and done.output.startswith(said), done.output
        assert "Traceback" not in done.output
    with pytest.raises(Exception, match="reference bundle|manifest"):
        callosum.load_network(published.net[:8])
    assert sorted(p.name for p in folder.rglob("*")) == before


def test_publish_refuses_a_bundle_over_the_limit(published: Published, tmp_path, monkeypatch) -> None:
    out = Path(shutil.copytree(published.bundle, tmp_path / "reference"))
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    monkeypatch.setattr(P, "LIMIT_BYTES", 1000)
    done = invoke("publish", "--db", published.db, "--studies", "tiny-ref", "--out", str(out))
    assert done.exit_code == 2 and "MB over its 0.00 MB limit: publish fewer studies" in said(done), done.output
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reference"]  # no build folder left


def test_a_failing_publish_leaves_the_old_bundle_whole(published: Published, tmp_path, monkeypatch) -> None:
    out = Path(shutil.copytree(published.bundle, tmp_path / "reference"))
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(P, "_finish", broken)  # after the rows and weights are copied, before the swap
    done = invoke("publish", "--db", published.db, "--studies", "tiny-ref", "--out", str(out))
    assert done.exit_code == 2 and "No space left on device" in done.output, done.output
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reference"]
    monkeypatch.undo()
    again = invoke("publish", "--db", published.db, "--studies", "tiny-ref", "--out", str(out))
    assert again.exit_code == 0, again.output  # replaced whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reference"]
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "notes.txt").write_text("mine")
    refused = invoke("publish", "--db", published.db, "--studies", "tiny-ref", "--out", str(tmp_path / "elsewhere"))
    assert refused.exit_code == 2 and "holds files no bundle has (notes.txt)" in refused.output
    unknown = invoke("publish", "--db", published.db, "--studies", "nosuch", "--out", str(out))
    assert unknown.exit_code == 2 and "--studies: no study 'nosuch'" in unknown.output


def test_a_non_editable_install_carries_the_bundle(published: Published, tmp_path: Path) -> None:
    """``pip install .`` (not editable) puts the bundle in callosum/reference, and the
    installed callosum reads it from there, with no $CALLOSUM_REFERENCE."""
    source = tmp_path / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for folder in ("callosum", "framework", "plugins"):
        shutil.copytree(ROOT / folder, source / folder, ignore=ignore)
    shutil.copytree(published.bundle, source / "reference", ignore=ignore)
    site = tmp_path / "site"
    pip = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--no-index"]
    subprocess.run([*pip, "--target", str(site), str(source)], check=True, capture_output=True, cwd=tmp_path)
    installed = site / "callosum" / "reference"
    assert (installed / MANIFEST).is_file() and (installed / "weights" / f"{published.net}.pt").is_file()
    env = {k: v for k, v in os.environ.items() if k != "CALLOSUM_REFERENCE"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(site), env.get("PYTHONPATH")]))
    (tmp_path / "fresh").mkdir()
    script = "import sys; from callosum.framework.cli import app; sys.argv = ['callosum', 'results', 'tiny-ref']; app()"
    done = subprocess.run(
        [sys.executable, "-c", script], env=env, cwd=tmp_path / "fresh", capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert "net [reference]" in done.stdout


def test_the_committed_bundle_if_any_verifies_within_the_limit() -> None:
    from callosum.framework.store.bundle import load_bundle

    folder = ROOT / "reference"
    if not (folder / MANIFEST).is_file():
        pytest.skip("nothing published yet (reference/ has no manifest.json)")
    bundle = load_bundle(folder)
    assert bundle is not None and bundle.manifest.total_bytes <= P.LIMIT_BYTES


RESULTS_PAGES = [ROOT / "README.md", *sorted((ROOT / "docs" / "results").glob("*.md"))]


@pytest.fixture(scope="module")
def pages_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One cache for the page checks of a worker: the bundle's database expanded once."""
    return tmp_path_factory.mktemp("pages-cache")


# one test a page: the pages spread over the xdist workers
@pytest.mark.parametrize("page", RESULTS_PAGES, ids=[p.name for p in RESULTS_PAGES])
def test_the_results_pages_print_what_the_committed_bundle_holds(page, pages_cache, tmp_path, monkeypatch) -> None:
    """Every command block of the results pages and the README, printed afresh from the
    committed bundle (a fresh clone's view: no database of one's own), is what the page
    shows: no number on them is typed by hand or left stale."""
    if not (ROOT / "reference" / MANIFEST).is_file():
        pytest.skip("nothing published yet (reference/ has no manifest.json)")
    monkeypatch.delenv("CALLOSUM_REFERENCE", raising=False)
    monkeypatch.setenv("CALLOSUM_CACHE", str(pages_cache))
    monkeypatch.chdir(tmp_path)  # the default database, results.db here, holds nothing
    done = CliRunner().invoke(app, ["report", "pages", str(page), "--check"])
    assert done.exit_code == 0, done.output


def test_a_bundle_of_another_format_is_refused_in_one_line(tmp_path):
    from callosum.framework.store.bundle import BundleError, read_manifest

    for old, fix in ((1, "rebuild the bundle"), (99, "upgrade callosum")):
        (tmp_path / MANIFEST).write_text(json.dumps({"format": old}))
        with pytest.raises(BundleError, match=f"bundle format {old}, not this callosum's 2: {fix}"):
            read_manifest(tmp_path)

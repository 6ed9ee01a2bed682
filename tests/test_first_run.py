"""A new user's first run (issue 34, requirement 6): numba kernels cached on disk, a first
line before the plugins load, a line as each stage starts (naming its run), a compile
announced, the cache in the user's cache directory, and a runtime-only main install."""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
import tomllib
from importlib.metadata import version
from pathlib import Path

import numba as nb
import pytest

from callosum.framework import progress
from callosum.framework.store import cache

ROOT = Path(__file__).resolve().parents[1]
CALLOSUM = str(Path(sys.executable).with_name("callosum"))
JIT = {"njit", "jit", "generated_jit"}


def _kernels() -> list[tuple[str, int, ast.expr]]:
    """Every numba ``jit``/``njit`` decorator under framework/ and plugins/: (file, line, decorator)."""
    found = []
    for path in sorted([*ROOT.glob("framework/**/*.py"), *ROOT.glob("plugins/**/*.py")]):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.FunctionDef):
                for deco in node.decorator_list:
                    func = deco.func if isinstance(deco, ast.Call) else deco
                    name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
                    if name in JIT:
                        found.append((str(path.relative_to(ROOT)), deco.lineno, deco))
    return found


def test_every_numba_kernel_is_cached_on_disk() -> None:
    """``cache=True`` on each: a second process on a machine loads the kernels numba
    compiled the first time (in ``__pycache__`` beside the module, or ``$NUMBA_CACHE_DIR``)."""
    kernels = _kernels()
    assert len(kernels) > 20  # the two-arm and planar-chain kernels, the nf1 planners' …
    uncached = [
        f"{where}:{line}"
        for where, line, deco in kernels
        if not (
            isinstance(deco, ast.Call)
            and any(
                k.arg == "cache" and isinstance(k.value, ast.Constant) and k.value.value is True for k in deco.keywords
            )
        )
    ]
    assert not uncached, f"numba kernels without cache=True: {uncached}"


STUDY = """\
name = "first"
seed = 0

[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
evaluation = { n = 20, record = 1 }

[[runs]]
label = "line"
planner = { name = "straight-line" }
"""


def test_the_first_line_comes_before_the_plugins_load_and_each_stage_names_its_run(tmp_path) -> None:
    """`callosum run`: its first line is printed before torch, numba or the plugins are
    imported (``-X importtime`` writes each import to stderr as it happens, in order with
    the command's own lines), then the study, then each stage of each run as it starts."""
    (tmp_path / "first.toml").write_text(STUDY)
    env = os.environ | {"CALLOSUM_CACHE": str(tmp_path / "cache"), "COLUMNS": "300"}
    args = [sys.executable, "-X", "importtime", CALLOSUM, "run", "first.toml"]
    done = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    lines = done.stderr.splitlines()
    said = [i for i, line in enumerate(lines) if not line.startswith("import time:")]
    imported = {line.rsplit("|", 1)[-1].strip(): i for i, line in enumerate(lines) if line.startswith("import time:")}
    assert lines[said[0]] == "first.toml: loading the study and its plugins…"
    for heavy in ("torch", "numba", "rerun", "pandas", "matplotlib", "callosum.plugins"):
        assert heavy not in imported or imported[heavy] > said[0], f"{heavy} is imported before the first line"
    own = [lines[i] for i in said]
    assert own[1] == "study 'first': 1 run (results in sqlite:///results.db)…"
    stages = [re.sub(r"^run [0-9a-f]{16} line: ", "", line) for line in own[2:] if line.startswith("run ")]
    assert len(stages) == len(own) - 2, own  # every later line names its run
    assert [s for s in stages if not s.startswith("compiling numba kernels")] == [
        "sampling 20 evaluation problems (posture-to-posture)…",
        "planning them with straight-line…",
        "scoring 20 trajectories…",
        "recording 1 rollouts (a rerun file)…",
        "finished",
    ]
    assert "study 'first': 1 finished" in done.stdout


def test_a_numba_compile_announces_itself_once_per_stage_and_names_the_run(capsys) -> None:
    @nb.njit  # a fresh kernel: compiled on its first call
    def twice(x):
        return 2 * x

    @nb.njit
    def thrice(x):
        return 3 * x

    with progress.running("run 0123456789abcdef demo"):
        with progress.stage("planning 5 problems (details)"):
            twice(1)
            twice(1.5)  # a second signature in the same stage: announced once
            with progress.stage("building the map"):
                thrice(1)
            thrice(2.5)  # the enclosing stage again: announced for it
    lines = capsys.readouterr().err.splitlines()
    run = "run 0123456789abcdef demo: "
    note = " (their first use on this machine; cached on disk after)…"
    assert lines == [
        f"{run}planning 5 problems (details)…",
        f"{run}compiling numba kernels for planning 5 problems{note}",
        f"{run}building the map…",
        f"{run}compiling numba kernels for building the map{note}",
        f"{run}compiling numba kernels for planning 5 problems{note}",
    ]


def test_outside_a_run_only_a_stage_block_announces_a_compile(capsys) -> None:
    """A plain ``stage(...)`` line outside any run leaves nothing behind: a later compile
    (a test's, a library's) stays quiet; one inside ``with stage(...)`` is announced."""

    @nb.njit
    def once(x):
        return x + 1

    @nb.njit
    def later(x):
        return x - 1

    progress.stage("sampling 3 problems")
    once(1)
    with progress.stage("building the map"):
        later(1)
    later(1.5)
    note = " (their first use on this machine; cached on disk after)…"
    assert capsys.readouterr().err.splitlines() == [
        "sampling 3 problems…",
        "building the map…",
        f"compiling numba kernels for building the map{note}",
    ]


def test_progress_lines_inside_a_run_name_it(monkeypatch, capsys) -> None:
    monkeypatch.setenv("CALLOSUM_PROGRESS_S", "0")
    with progress.running("run 0123456789abcdef demo"):
        with progress.progress_bar(2, "planning (nf1)") as bar:
            bar(2)
    assert capsys.readouterr().err.splitlines()[-1].startswith("run 0123456789abcdef demo: planning (nf1): 2/2 (100%)")


def test_the_cache_defaults_to_the_users_cache_directory(tmp_path, monkeypatch) -> None:
    """Not the working directory: a map is built once per machine; $CALLOSUM_CACHE overrides."""
    import platformdirs

    monkeypatch.delenv("CALLOSUM_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))  # where platformdirs looks on Linux
    monkeypatch.chdir(tmp_path)
    assert cache.cache_dir() == Path(platformdirs.user_cache_dir("callosum", appauthor=False))
    if sys.platform.startswith("linux"):
        assert cache.cache_dir() == tmp_path / "xdg" / "callosum"
    assert not cache.cache_dir().is_relative_to(Path.cwd()) or "xdg" in cache.cache_dir().parts
    monkeypatch.setenv("CALLOSUM_CACHE", str(tmp_path / "mine"))
    assert cache.cache_dir() == tmp_path / "mine"
    monkeypatch.setenv("CALLOSUM_CACHE", "")  # empty: as if unset, not the working directory
    assert cache.cache_dir() == Path(platformdirs.user_cache_dir("callosum", appauthor=False))


def test_tests_keep_out_of_the_users_cache() -> None:
    """conftest points $CALLOSUM_CACHE at a temporary folder for the whole session."""
    assert os.environ.get("CALLOSUM_CACHE") and cache.cache_dir() != cache.default_dir()


def test_the_cli_loads_no_heavy_library_on_import() -> None:
    """`callosum --help`, `--version` and every command's first line come before torch,
    numba, rerun, pandas and matplotlib load (each costs from 0.1 s to a second)."""
    code = "import sys, callosum.framework.cli; print(sorted(set(sys.modules) & {HEAVY!r}))"
    heavy = {"torch", "numba", "rerun", "pandas", "matplotlib"}
    done = subprocess.run(
        [sys.executable, "-c", code.replace("{HEAVY!r}", repr(heavy))], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_version_is_the_packages() -> None:
    from typer.testing import CliRunner

    from callosum.framework.cli import app

    out = CliRunner().invoke(app, ["--version"])
    assert out.exit_code == 0 and out.output.strip() == f"callosum {version('callosum')}"
    assert version("callosum") == PYPROJECT["version"], "the installed metadata is stale: reinstall (pip install -e .)"


@pytest.mark.parametrize("tool", ["pytest", "ruff", "mypy"])
def test_the_main_install_is_runtime_only(tool) -> None:
    """`pip install callosum` installs no test tool; `pip install "callosum[test]"` does."""
    name = lambda requirement: re.split(r"[\s\[<>=!~;]", requirement, maxsplit=1)[0].lower()
    assert tool not in {name(r) for r in PYPROJECT["dependencies"]}
    assert tool in {name(r) for r in PYPROJECT["optional-dependencies"]["test"]}
    assert "platformdirs" in {name(r) for r in PYPROJECT["dependencies"]}

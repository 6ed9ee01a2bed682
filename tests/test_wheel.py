"""The installed names: a built wheel holds callosum, callosum.framework, callosum.plugins
and callosum.reference (from the repository's framework/, plugins/ and reference/ folders;
tests/test_reference_bundle.py installs a published bundle) and no top-level name that
could clash with another distribution's."""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out, src = tmp_path_factory.mktemp("wheel"), tmp_path_factory.mktemp("source")
    for name in ("callosum", "framework", "plugins", "reference"):  # a copy: the build leaves no build/ in the checkout
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), str(src)],
        check=True,
        capture_output=True,
    )
    (found,) = out.glob("callosum-*.whl")
    return found


def test_wheel_has_only_the_callosum_namespace(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))}
    assert tops == {"callosum"}
    sources = {p.relative_to(ROOT).as_posix() for d in ("framework", "plugins") for p in (ROOT / d).rglob("*.py")}
    packaged = {n.removeprefix("callosum/") for n in names if n.endswith(".py")}
    assert sources <= packaged, f"not in the wheel (add their packages to pyproject.toml): {sorted(sources - packaged)}"


def test_wheel_imports_in_a_clean_venv(wheel, tmp_path):
    subprocess.run([sys.executable, "-m", "venv", str(tmp_path / "venv")], check=True)
    py = tmp_path / "venv" / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)], check=True)
    # dependencies from this test environment, appended after the clean venv's own site-packages
    env = {"PYTHONPATH": sysconfig.get_paths()["purelib"], "PATH": "/usr/bin:/bin"}
    code = (
        "import callosum, callosum.framework.cli, callosum.plugins.architectures.recurrent\n"
        "from callosum import hookimpl\n"
        "from callosum.api import Network, check_component, hookimpl as one; assert one is hookimpl\n"
        "from callosum.framework.plugins import registry\n"
        "print(callosum.__file__); print(sorted({k for k, _ in registry().entries}))"
    )
    run = subprocess.run([str(py), "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    where, kinds = run.stdout.splitlines()
    assert Path(where).is_relative_to(tmp_path / "venv"), where  # the wheel's copy, not the checkout
    assert all(kind in kinds for kind in ("body", "task", "planner", "architecture", "probe", "executor"))

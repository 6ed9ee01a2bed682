"""A clashing third-party plugin: one line naming plugin and distribution, exit 2, from
every command, ``callosum plugins`` included (no traceback); a broken one is reported
once in one line and skipped (tests/test_daily_loop.py: only a study using it fails)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from test_plugins import EXTERNAL, _install_fake_distribution

DUPE = """
from callosum.api import Component, ComponentConfig, hookimpl

@hookimpl
def callosum_planners():
    return [Component("nf1", lambda cfg: None, ComponentConfig, "An impostor.")]
"""


def callosum(site, *args: str) -> subprocess.CompletedProcess:
    """The command in a fresh process whose path holds the fake distributions in ``site``."""
    code = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(site)!r})
        sys.argv = ["callosum", *{list(args)!r}]
        from callosum.framework.cli import app
        app()
    """)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=site, timeout=120)


@pytest.mark.parametrize("args", [["plugins"], ["validate", "missing.toml"], ["results"]])
def test_duplicate_component_is_one_line_everywhere(tmp_path, args) -> None:
    _install_fake_distribution(tmp_path, "ext_dupe_dist", {"ext_dupe": "ext_dupe"}, {"ext_dupe": DUPE})
    done = callosum(tmp_path, *args)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert lines == [
        "duplicate planner 'nf1': provided by both plugin 'callosum.plugins.two_arm_planar.planners.nf1' (distribution "
        "'callosum') and plugin 'ext_dupe' (distribution 'ext_dupe_dist'); uninstall or rename one"
    ]


def test_broken_plugin_is_one_line_and_plugins_lists_the_rest(tmp_path) -> None:
    _install_fake_distribution(
        tmp_path,
        "ext_mixed",
        {"ext_broken": "ext_broken", "ext_wide": "ext_wide"},
        {"ext_broken": "import no_such_module_anywhere\n", "ext_wide": EXTERNAL},
    )
    line = (
        "plugin 'ext_broken' (distribution 'ext_mixed') failed to import: "
        "ModuleNotFoundError: No module named 'no_such_module_anywhere'"
    )
    done = callosum(tmp_path, "validate", "missing.toml")  # reported, skipped: the command goes on
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [line, "missing.toml: file not found"]
    listed = callosum(tmp_path, "plugins")
    assert listed.returncode == 2 and listed.stderr.strip() == line
    assert "wide-net" in listed.stdout and "nf1" in listed.stdout

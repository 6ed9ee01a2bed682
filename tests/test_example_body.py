"""The example body distribution (``examples/callosum-example-body``): pip installs it,
``callosum plugins`` lists it and its own tests pass; in this process, where it is
installed, it passes the body contract check; and the code "Writing a body" in
docs/plugins.md shows is the package's own.

As in ``test_example_plugin`` (the nets example), it is installed with ``pip install
--target`` into a folder only this module's subprocesses see: the shared environment,
whose other tests require only built-in components, never sees it.
"""

from __future__ import annotations

import importlib.util
import re
import shutil
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpers import pip_target_install, run_ok

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "callosum-example-body"
DOC = ROOT / "docs" / "plugins.md"
CALLOSUM = str(Path(sys.executable).with_name("callosum"))


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[dict[str, str], Path]]:
    """(environment that sees the installed example, a copy of its source tree)."""
    env, source, site = pip_target_install(EXAMPLE, tmp_path_factory.mktemp("example-body"))
    yield env, source
    shutil.rmtree(site)


def test_plugins_lists_the_installed_body(installed):
    env, source = installed
    listing = run_ok([CALLOSUM, "plugins"], env, source.parent).stdout
    line = next((row for row in listing.splitlines() if "reacher-with-post" in row), "")
    assert "body" in line and "example_body" in line, listing


def test_its_own_tests_pass(installed):
    env, source = installed
    run_ok([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(source / "tests")], env, source)


def test_it_passes_the_contract_check_where_installed():
    if importlib.util.find_spec("callosum_example_body") is None:
        pytest.skip("callosum-example-body is not installed here (pip install -e examples/callosum-example-body)")
    from callosum.api import check_component

    assert check_component("body", "reacher-with-post").n_joints == 2


def _section(title: str) -> str:
    text = DOC.read_text()
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end]


def test_the_docs_walk_through_the_package_code():
    section = _section("Writing a body")
    sources = {
        "python": "\n".join(p.read_text() for p in sorted((EXAMPLE / "src").rglob("*.py"))),
        "toml": (EXAMPLE / "pyproject.toml").read_text(),
    }
    blocks = re.findall(r"```(python|toml)\n(.*?)```", section, re.S)
    assert len(blocks) >= 4, "the section shows the package's code"
    for lang, block in blocks:
        if "check_component" in block:  # how to run the check, not package code
            continue
        # methods are shown unindented, two blank lines apart (how ruff formats a markdown block)
        method = textwrap.indent(re.sub(r"\n\n\n+", "\n\n", block), "    ").strip()
        assert block.strip() in sources[lang] or method in sources[lang], f"not in the package verbatim:\n{block}"

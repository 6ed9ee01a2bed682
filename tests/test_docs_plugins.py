"""Every plugin example in docs/plugins.md runs and passes the contract checker, imports
callosum through ``callosum.api`` alone, and the page's reference is ``callosum.api``'s
docstrings as they are now."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from callosum.api import check_component
from callosum.framework.plugin_docs import render_reference
from callosum.framework.plugins import HOOKS

DOC = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"
BLOCKS = [b for b in re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S) if "@hookimpl" in b]
KIND_OF_HOOK = {hook: kind for kind, hook in HOOKS.items()}


def test_the_tutorial_has_one_example_per_kind():
    hooks = [h for block in BLOCKS for h in re.findall(r"^def (callosum_\w+)\(", block, re.M)]
    assert sorted(hooks) == sorted(HOOKS.values())


@pytest.mark.parametrize("source", BLOCKS, ids=[re.search(r"^def (callosum_\w+)", b, re.M)[1] for b in BLOCKS])
def test_example_passes_the_checker(source):
    namespace: dict = {"__name__": "docs_plugins_example"}
    exec(compile(source, str(DOC), "exec"), namespace)
    hook = next(name for name in namespace if name in KIND_OF_HOOK)
    for component in namespace[hook]():
        check_component(KIND_OF_HOOK[hook], component)


@pytest.mark.parametrize("source", BLOCKS, ids=[re.search(r"^def (callosum_\w+)", b, re.M)[1] for b in BLOCKS])
def test_example_imports_callosum_through_the_api_alone(source):
    imported = re.findall(r"^(?:from|import) (callosum[\w.]*)", source, re.M)
    assert "callosum.api" in imported
    # the body example extends the built-in body (a plugin, not the framework)
    assert all(name == "callosum.api" or name.startswith("callosum.plugins.") for name in imported), imported


def test_reference_is_rendered_from_the_api_docstrings():
    text = DOC.read_text()
    assert render_reference(text) == text, "regenerate it: .venv/bin/python -m callosum.framework.plugin_docs"

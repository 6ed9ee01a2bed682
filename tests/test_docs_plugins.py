"""Every plugin example in docs/plugins.md runs and passes the contract checker."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from callosum.framework.plugins import HOOKS
from callosum.framework.testing import check_component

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

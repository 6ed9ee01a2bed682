"""Plugin discovery: built-ins, entry points from outside the repo, duplicates, failures."""

from __future__ import annotations

import inspect
import sys
import textwrap
from pathlib import Path

import pytest

from callosum.framework import hookspecs
from callosum.framework.components import KINDS
from callosum.framework.plugins import HOOKS, PluginError, collect, plugin_manager, registry

EXTERNAL = """
from pydantic import Field
from callosum.api import Component, ComponentConfig, hookimpl

class WideConfig(ComponentConfig):
    units: int = Field(64, gt=0)

@hookimpl
def callosum_architectures():
    return [Component("wide-net", lambda cfg: cfg.units, WideConfig, "An external test architecture.")]
"""


def _install_fake_distribution(root: Path, dist: str, entry_points: dict[str, str], modules: dict[str, str]) -> None:
    """A minimal installed distribution on sys.path: a .dist-info with entry_points.txt."""
    info = root / f"{dist}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    lines = "\n".join(f"{k} = {v}" for k, v in entry_points.items())
    (info / "entry_points.txt").write_text(f"[callosum]\n{lines}\n")
    for name, source in modules.items():
        (root / f"{name}.py").write_text(textwrap.dedent(source))


@pytest.fixture
def site(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    for name in ("ext_wide", "ext_broken", "ext_dupe"):
        sys.modules.pop(name, None)


def test_every_builtin_kind_is_present():
    reg = registry()
    for kind in ("body", "task", "planner", "executor"):
        assert reg.names(kind), kind
    assert "two-arm-planar" in reg.names("body") and {"nf1", "straight-line"} <= set(reg.names("planner"))
    assert all(e.provider.startswith("callosum.plugins.") for e in reg.entries.values())


def test_every_hook_is_documented():
    assert set(HOOKS) == set(KINDS)
    for hook in HOOKS.values():
        doc = inspect.getdoc(getattr(hookspecs, hook))
        assert doc and len(doc.split()) >= 10, f"{hook} lacks reference docs"


def test_components_have_summary_and_config_model():
    for entry in registry().entries.values():
        c = entry.component
        assert c.summary and "\n" not in c.summary
        c.config()  # every default config validates
        assert c.config.model_config.get("extra") == "forbid"


def test_external_plugin_discovered_through_entry_point(site):
    _install_fake_distribution(site, "ext_wide_dist", {"ext_wide": "ext_wide"}, {"ext_wide": EXTERNAL})
    pm, failures = plugin_manager()
    reg = collect(pm, failures)
    assert failures == {}
    assert reg.entries[("architecture", "wide-net")].provider == "ext_wide"
    assert reg.get("architecture", "wide-net").build({"units": 8}) == 8


def test_broken_plugin_is_reported_and_others_still_load(site):
    _install_fake_distribution(
        site,
        "ext_mixed",
        {"ext_broken": "ext_broken", "ext_wide": "ext_wide"},
        {"ext_broken": "import no_such_module_anywhere\n", "ext_wide": EXTERNAL},
    )
    reg = collect(*plugin_manager())
    assert "ext_broken" in reg.failures and "no_such_module_anywhere" in reg.failures["ext_broken"]
    assert "wide-net" in reg.names("architecture") and "nf1" in reg.names("planner")


def test_duplicate_name_names_both_providers(site):
    dupe = """
    from callosum.api import Component, ComponentConfig, hookimpl

    @hookimpl
    def callosum_planners():
        return [Component("nf1", lambda cfg: None, ComponentConfig, "An impostor.")]
    """
    _install_fake_distribution(site, "ext_dupe_dist", {"ext_dupe": "ext_dupe"}, {"ext_dupe": dupe})
    with pytest.raises(PluginError, match=r"duplicate planner 'nf1'.*two_arm_planar\.planners\.nf1.*ext_dupe"):
        collect(*plugin_manager())


def test_unknown_component_lists_known_names():
    with pytest.raises(PluginError, match=r"unknown planner 'nf2' \(known: .*nf1"):
        registry().get("planner", "nf2")

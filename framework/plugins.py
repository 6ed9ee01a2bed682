"""Plugin manager and component registry.

Built-in plugins are registered first, then every entry point of the ``callosum`` group.
A third-party plugin that fails to import is recorded in :attr:`Registry.failures` and
skipped; two components of one kind with the same name are an error naming both.
"""

from __future__ import annotations

import importlib
import importlib.metadata
from dataclasses import dataclass, field
from functools import lru_cache

import pluggy

from framework import hookspecs
from framework.components import KINDS, Component, Kind

ENTRY_POINT_GROUP = "callosum"
BUILTIN_PLUGINS = (
    "plugins.two_arm_planar",
    "plugins.tasks.posture_to_posture",
    "plugins.tasks.self_touching",
    "plugins.tasks.visual_target",
    "plugins.tasks.dual",
    "plugins.planners.nf1",
    "plugins.planners.straight_line",
    "plugins.architectures.feedforward",
    "plugins.architectures.recurrent",
    "plugins.executors.local",
    "plugins.executors.dask",
    "plugins.probes.time_course",
    "plugins.probes.preferred_direction",
    "plugins.probes.posture_field",
    "plugins.probes.receptive_field",
    "plugins.probes.bimanual",
    "plugins.probes.collision_decoder",
    "plugins.probes.lesion",
    "plugins.probes.fixed_points",
)
HOOKS: dict[Kind, str] = {kind: f"callosum_{kind}s" for kind in KINDS}
HOOKS["body"] = "callosum_bodies"


class PluginError(Exception):
    """A plugin or component problem the user must fix (duplicate, unknown name)."""


@dataclass(frozen=True)
class Entry:
    kind: Kind
    component: Component
    provider: str


@dataclass
class Registry:
    """Every component of every kind, with the plugin that provides it."""

    entries: dict[tuple[Kind, str], Entry] = field(default_factory=dict)
    failures: dict[str, str] = field(default_factory=dict)

    def add(self, kind: Kind, component: Component, provider: str) -> None:
        key = (kind, component.name)
        if key in self.entries:
            other = self.entries[key].provider
            raise PluginError(
                f"duplicate {kind} {component.name!r}: provided by both {other!r} and {provider!r}"
            )
        self.entries[key] = Entry(kind, component, provider)

    def names(self, kind: Kind) -> list[str]:
        return sorted(name for k, name in self.entries if k == kind)

    def get(self, kind: Kind, name: str) -> Component:
        try:
            return self.entries[(kind, name)].component
        except KeyError:
            known = ", ".join(self.names(kind)) or "none"
            raise PluginError(f"unknown {kind} {name!r} (known: {known})") from None


def plugin_manager() -> tuple[pluggy.PluginManager, dict[str, str]]:
    """A manager with built-ins and entry-point plugins loaded; returns import failures."""
    pm = pluggy.PluginManager("callosum")
    pm.add_hookspecs(hookspecs)
    for module in BUILTIN_PLUGINS:
        pm.register(importlib.import_module(module), name=module)
    failures: dict[str, str] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if pm.get_plugin(ep.name) is not None:
            continue
        try:
            plugin = ep.load()
        except Exception as exc:  # a broken plugin must not take the others down
            failures[ep.name] = f"{type(exc).__name__}: {exc}"
            continue
        pm.register(plugin, name=ep.name)
    return pm, failures


def collect(pm: pluggy.PluginManager, failures: dict[str, str] | None = None) -> Registry:
    """Call every hook implementation separately so each component knows its provider."""
    registry = Registry(failures=dict(failures or {}))
    for kind, hook_name in HOOKS.items():
        for impl in getattr(pm.hook, hook_name).get_hookimpls():
            for component in impl.function() or []:
                registry.add(kind, component, impl.plugin_name)
    return registry


@lru_cache(maxsize=1)
def registry() -> Registry:
    """The process-wide registry (built once)."""
    return collect(*plugin_manager())

"""Plugin manager and component registry.

Built-in plugins are registered first, then every entry point of the ``callosum`` group.
A third-party plugin that fails to import is recorded in :attr:`Registry.failures` and
skipped: the command line reports it once, one line naming the plugin, its distribution
and the error (:func:`check_plugins`), and goes on; only a study that names a component
it would have provided fails, its "unknown component" error naming the failed plugins.
Two components of one kind with the same name are an error naming both, which every
command refuses.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import pluggy

from callosum.framework import hookspecs
from callosum.framework.components import KINDS, Component, Kind

ENTRY_POINT_GROUP = "callosum"
BUILTIN_PLUGINS = (
    "callosum.plugins.two_arm_planar",
    "callosum.plugins.planar_chain",
    "callosum.plugins.tasks.posture_to_posture",
    "callosum.plugins.tasks.self_touching",
    "callosum.plugins.tasks.visual_target",
    "callosum.plugins.tasks.dual",
    "callosum.plugins.tasks.visual_to_touch",
    "callosum.plugins.two_arm_planar.planners.nf1",
    "callosum.plugins.two_arm_planar.planners.nf1_one_arm",
    "callosum.plugins.two_arm_planar.planners.nf1_clear",
    "callosum.plugins.two_arm_planar.planners.straight_line",
    "callosum.plugins.architectures.feedforward",
    "callosum.plugins.architectures.recurrent",
    "callosum.plugins.architectures.subcortical",
    "callosum.plugins.architectures.layered",
    "callosum.plugins.executors.local",
    "callosum.plugins.executors.dask",
    "callosum.plugins.probes.time_course",
    "callosum.plugins.probes.jpca",
    "callosum.plugins.probes.preferred_direction",
    "callosum.plugins.probes.posture_field",
    "callosum.plugins.probes.receptive_field",
    "callosum.plugins.probes.bimanual",
    "callosum.plugins.probes.collision_decoder",
    "callosum.plugins.probes.lesion",
    "callosum.plugins.probes.fixed_points",
    "callosum.plugins.probes.closed_loop_fixed_points",
    "callosum.plugins.probes.gate_clearance",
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
    distributions: dict[str, str] = field(default_factory=dict)  # plugin name -> its distribution

    def add(self, kind: Kind, component: Component, provider: str) -> None:
        key = (kind, component.name)
        if key in self.entries:
            other = self.entries[key].provider
            raise PluginError(
                f"duplicate {kind} {component.name!r}: provided by both {self._plugin(other)} and "
                f"{self._plugin(provider)}; uninstall or rename one"
            )
        self.entries[key] = Entry(kind, component, provider)

    def _plugin(self, name: str) -> str:
        dist = self.distributions.get(name)
        return f"plugin {name!r}" + (f" (distribution {dist!r})" if dist else "")

    def failure_lines(self) -> list[str]:
        """One line per plugin that failed to import, naming it and its distribution."""
        return [f"{self._plugin(name)} failed to import: {why}" for name, why in sorted(self.failures.items())]

    def names(self, kind: Kind) -> list[str]:
        return sorted(name for k, name in self.entries if k == kind)

    def get(self, kind: Kind, name: str) -> Component:
        try:
            return self.entries[(kind, name)].component
        except KeyError:
            known = ", ".join(self.names(kind)) or "none"
            broken = "".join(f"; {line}: it may provide {name!r}" for line in self.failure_lines())
            raise PluginError(f"unknown {kind} {name!r} (known: {known}){broken}") from None


def plugin_manager() -> tuple[pluggy.PluginManager, dict[str, str]]:
    """A manager with built-ins and entry-point plugins loaded; returns import failures."""
    pm = pluggy.PluginManager("callosum")
    pm.add_hookspecs(hookspecs)
    for module in BUILTIN_PLUGINS:
        pm.register(importlib.import_module(module), name=module)
    failures: dict[str, str] = {}
    distributions = dict.fromkeys(BUILTIN_PLUGINS, "callosum")
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if pm.get_plugin(ep.name) is not None:
            continue
        distributions[ep.name] = ep.dist.name if ep.dist is not None else "?"
        try:
            plugin = ep.load()
        except Exception as exc:  # a broken plugin must not take the others down
            failures[ep.name] = " ".join(f"{type(exc).__name__}: {exc}".split())  # one line
            continue
        pm.register(plugin, name=ep.name)
    pm.callosum_distributions = distributions  # type: ignore[attr-defined]  # read by collect()
    return pm, failures


def collect(pm: pluggy.PluginManager, failures: dict[str, str] | None = None) -> Registry:
    """Call every hook implementation separately so each component knows its provider."""
    registry = Registry(failures=dict(failures or {}), distributions=getattr(pm, "callosum_distributions", {}))
    for kind, hook_name in HOOKS.items():
        for impl in getattr(pm.hook, hook_name).get_hookimpls():
            for component in impl.function() or []:
                registry.add(kind, component, impl.plugin_name)
    return registry


@lru_cache(maxsize=1)
def registry() -> Registry:
    """The process-wide registry (built once)."""
    return collect(*plugin_manager())


_REPORTED: set[str] = set()  # failure lines already said in this process


def check_plugins(say: Callable[[str], None] | None = None) -> None:
    """Raise :class:`PluginError` for a duplicate component; report each plugin that
    failed to import once per process (``say``, default stderr: one line naming the
    plugin, its distribution and the error), which is then skipped. Free when no
    third-party plugin is installed: only then can either happen, and only then is the
    registry built here."""
    if not any(True for _ in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)):
        return
    for line in registry().failure_lines():
        if line not in _REPORTED:
            _REPORTED.add(line)
            (say or _stderr)(line)


def _stderr(line: str) -> None:
    sys.stderr.write(line + "\n")

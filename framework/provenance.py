"""Which code produced a result, so that a cache or a finished run is never reused for
code that has changed since (a sigmoid→tanh edit must retrain, not load sigmoid weights).

A component's code id names its distribution and version and hashes its source: the
module its factory is defined in and every module of the same plugin package that it
imports, transitively (read from the source files, not from what happens to be
imported). The plugin package is ``callosum.plugins.<name>`` for a built-in and the
top-level package otherwise; the framework's own modules are not part of it (a change
to the framework that changes results bumps the format numbers of its caches).
"""

from __future__ import annotations

import ast
import hashlib
import importlib.metadata
import importlib.util
import inspect
import platform
import subprocess
import sys
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

PACKAGES = ("callosum", "torch", "numpy", "numba", "scipy", "pydantic", "sqlalchemy")  # recorded per run


def code_of(obj: Any) -> str:
    """The code id of a component factory (a class or function: its module) or of a
    built component (its class's module)."""
    return code_id(obj.__module__ if isinstance(obj, type) or inspect.isfunction(obj) else type(obj).__module__)


@lru_cache(maxsize=None)
def code_id(module: str) -> str:
    """``"<distribution> <version> src:<hash>"`` of ``module`` and the modules of its plugin
    package it imports (``src:-`` when no source file can be found)."""
    files = _closure(module, plugin_root(module))
    digest = hashlib.sha256()
    for name, path in sorted(files.items()):
        digest.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    dist, version = distribution(module)
    return f"{dist} {version} src:{digest.hexdigest()[:12] if files else '-'}"


def plugin_root(module: str) -> str:
    """The package a component's source hash covers: a built-in plugin's, every built-in
    plugin package it imports (``nf1`` plans other bodies with ``plugins/planners``) too."""
    parts = module.split(".")
    return "callosum.plugins" if parts[:2] == ["callosum", "plugins"] else parts[0]


def distribution(module: str) -> tuple[str, str]:
    """(name, version) of the installed distribution providing ``module``'s top-level
    package; ("unknown", "0") for a module no distribution declares (e.g. a test's)."""
    names = _distributions().get(module.split(".")[0], [])
    for name in names:
        try:
            return name, importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return "unknown", "0"


@lru_cache(maxsize=1)
def _distributions() -> dict[str, list[str]]:
    return dict(importlib.metadata.packages_distributions())


def _closure(module: str, root: str) -> dict[str, Path]:
    """Source files of ``module`` and of the modules under ``root`` it imports, transitively."""
    found: dict[str, Path] = {}
    todo = [module]
    while todo:
        name = todo.pop()
        if name in found:
            continue
        path = _source(name)
        if path is None:
            continue
        found[name] = path
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for imported in _imports(path, package):
            if imported == root or imported.startswith(root + "."):
                todo.append(imported)
    return found


def _source(name: str) -> Path | None:
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    origin = spec.origin if spec is not None else None
    return Path(origin) if origin and origin.endswith(".py") else None


def _imports(path: Path, package: str) -> set[str]:
    """Absolute names of the modules a source file imports (``from a import b`` counts
    both ``a`` and ``a.b``: ``b`` may be a submodule; names that are not are skipped)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_bytes(), str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{parent}.{base}" if base else parent
            out.add(base)
            out.update(f"{base}.{alias.name}" for alias in node.names)
    return out


def environment(code: Mapping[str, str] = {}) -> dict[str, Any]:
    """What a run records about where it ran: package versions (the core ones and the
    distribution of every component in ``code``, a run's code ids), the git commit of a
    source checkout, Python and platform."""
    packages: dict[str, str] = {}
    for name in PACKAGES:
        try:
            packages[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    for ident in code.values():
        dist, version, _ = ident.split(" ", 2)
        if dist != "unknown":
            packages[dist] = version
    return {
        "packages": dict(sorted(packages.items())),
        "git": git_commit(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
    }


@lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The commit of the checkout callosum runs from (``+dirty`` with uncommitted
    changes), or None when it is not a git checkout."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=30,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty else "")

"""The house rules of ``framework/``: its layers, no import circles, no upward imports,
no module importing another module's private (``_underscore``) names, and no module
over 400 lines (issue 30, requirement 6).

Every import counts: at module level, inside a function and under ``if TYPE_CHECKING:``
(a lazy import is still a dependency, and a type-only one still says which module knows
which). An import names the module it loads, or, for ``from package import name``, the
submodule ``name`` when there is one; the parent packages Python initialises on the way
are not counted.

The layers, from the bottom; a module may import its own layer's modules and any below
(:data:`LAYERS` is the table the test reads; a module belongs to the most specific entry
that names it or a package above it):

1. **base** — ``components``, ``configs``, ``seeds``, ``progress``, ``provenance``,
   ``hookspecs``, ``plugins`` (the registry): what every layer may use.
2. **contracts** — ``contracts`` (the protocols of each kind of component, the
   ``Problems`` arrays, ``RunShape``, ``Effector``), ``trainers`` (the trainer
   protocol), ``effectors`` (what the framework reads
   of a body's limbs, the default step), ``bodies`` (``BoxBody``: body members that follow
   from the others), ``capabilities`` (a network's optional parts),
   ``network`` (the one ``Network`` class) and ``drive.trajectories`` (what a planner
   returns): the plugin contract, which imports no framework machinery.
3. **checking** — ``testing`` and its ``testing_*`` modules: the contract checker, on the
   contracts and the registry alone (a plugin's tests load no training or storage).
4. **study** — study files, runs and their validation.
5. **store** — the results database, the caches, atomic files.
6. **drive** — rollout, scoring, the evaluation protocol, recording.
7. **plan** — configuration-space maps and teacher trajectories.
8. **learn** — datasets, the training loop, pairs, weighting, relabelling phases,
   sequences, a run's trained network.
9. **scored** — ``drive.scored`` (a run's network as it was scored, trained or from the
   cache), ``drive.gym_env`` and ``learn.bridges`` (``load_network``): the one home of
   everything above that needs a trained network.
10. **probes** — the probe context, recording, results, running probes.
11. **figures** — ``callosum plot``.
12. **reports** — ``callosum report NAME``: tables (and figures) that read a study's
    results, its probes and its networks (store, drive, learn, probes, figures).
13. **run** — ``resolve``, ``worker`` (one run, evaluated) and ``runner`` (a study's runs
    claimed, executed, recorded).
14. **tune** — ``callosum tune``: recipe searches as optuna studies, each trial a study
    run by the runner.
15. **facade** — ``framework/__init__.py`` (``callosum.framework.load_network``).
16. **cli** — the command line (``cli*``) and ``plugin_docs`` (``callosum plugins --docs``).
"""

from __future__ import annotations

import ast
import fnmatch
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "callosum.framework"  # the name framework/ is installed under
MAX_LINES = 400

LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("base", ("components", "configs", "seeds", "progress", "provenance", "hookspecs", "plugins")),
    ("contracts", ("contracts", "trainers", "effectors", "bodies", "capabilities", "network", "drive.trajectories")),
    ("checking", ("testing", "testing_*")),
    ("study", ("study",)),
    ("store", ("store",)),
    ("drive", ("drive",)),
    ("plan", ("plan",)),
    ("learn", ("learn",)),
    ("scored", ("drive.scored", "drive.gym_env", "learn.bridges")),
    ("probes", ("probes",)),
    ("figures", ("figures",)),
    ("reports", ("reports",)),
    ("run", ("resolve", "worker", "runner")),
    ("tune", ("tune",)),
    ("facade", ("__init__",)),
    ("cli", ("cli", "cli_*", "plugin_docs")),
)
"""Layers from the bottom, each with the modules (relative to ``callosum.framework``;
``__init__`` is the package itself) or packages it holds; ``*`` as in shell patterns."""


# -- the checker: plain functions of a folder and its package name -----------------------


@dataclass(frozen=True)
class Import:
    """``source`` imports ``target`` (both modules of the checked package) at ``line``;
    ``name``: the name taken from it (``from target import name``), if any."""

    source: str
    target: str
    line: int
    name: str | None

    def __str__(self) -> str:
        what = f"from {self.target} import {self.name}" if self.name else f"import {self.target}"
        return f"{self.source} (line {self.line}): {what}"


def modules(folder: Path, package: str) -> dict[str, Path]:
    """Every module under ``folder`` by its dotted name (``package`` for its ``__init__``)."""
    found = {}
    for path in sorted(folder.rglob("*.py")):
        parts = list(path.relative_to(folder).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        found[".".join([package, *parts])] = path
    return found


def imports(mods: dict[str, Path]) -> list[Import]:
    """Every import of one of ``mods`` by one of ``mods``, wherever it is in the file."""
    out = []
    for source, path in mods.items():
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    target = _known(alias.name, mods)
                    if target is not None:
                        out.append(Import(source, target, node.lineno, None))
            elif isinstance(node, ast.ImportFrom):
                base = _absolute(node, source, is_package)
                for alias in node.names:
                    submodule = f"{base}.{alias.name}"
                    if submodule in mods:
                        out.append(Import(source, submodule, node.lineno, None))
                    elif base in mods:
                        out.append(Import(source, base, node.lineno, alias.name))
    return out


def _absolute(node: ast.ImportFrom, source: str, is_package: bool) -> str:
    """The module a ``from … import`` names, relative imports resolved."""
    if not node.level:
        return node.module or ""
    parts = source.split(".") if is_package else source.split(".")[:-1]
    parts = parts[: len(parts) - (node.level - 1)]
    return ".".join([*parts, *([node.module] if node.module else [])])


def _known(name: str, mods: dict[str, Path]) -> str | None:
    """``import a.b.c``: the deepest of a.b.c, a.b, a that is one of ``mods``."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in mods:
            return ".".join(parts[:n])
    return None


def cycles(found: list[Import]) -> list[tuple[list[str], list[Import]]]:
    """Each strongly connected group of modules (Tarjan), sorted, with one circle of
    imports through it (the imports that close it, in order)."""
    graph: dict[str, dict[str, Import]] = {}
    for imp in found:
        if imp.source != imp.target:
            graph.setdefault(imp.source, {}).setdefault(imp.target, imp)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = set()
            while True:
                w = stack.pop()
                group.add(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(group)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [(sorted(group), _circle(graph, group)) for group in groups]


def _circle(graph: dict[str, dict[str, Import]], group: set[str]) -> list[Import]:
    """The shortest circle through the group's first module, by breadth-first search."""
    start = min(group)
    came: dict[str, Import] = {}
    todo = [start]
    while todo:
        v = todo.pop(0)
        for w, imp in sorted(graph.get(v, {}).items()):
            if w not in group or w in came:
                continue
            came[w] = imp
            if w == start:
                path = [imp]
                while path[0].source != start:
                    path.insert(0, came[path[0].source])
                return path
            todo.append(w)
    raise AssertionError(f"no circle through {start}")  # a strongly connected group has one


def layer_of(module: str, package: str, layers: tuple[tuple[str, tuple[str, ...]], ...]) -> int | None:
    """The index in ``layers`` of the most specific entry holding ``module``."""
    name = "__init__" if module == package else module.removeprefix(package + ".")
    best: tuple[int, int] | None = None  # (specificity, layer)
    for number, (_, entries) in enumerate(layers):
        for entry in entries:
            if fnmatch.fnmatchcase(name, entry) or name.startswith(entry + "."):
                score = len(entry.replace("*", ""))
                if best is None or score > best[0]:
                    best = (score, number)
    return None if best is None else best[1]


def upward(found: list[Import], package: str, layers: tuple[tuple[str, tuple[str, ...]], ...]) -> list[str]:
    """Each import of a module in a higher layer than the importer's."""
    out = []
    for imp in found:
        low, high = layer_of(imp.source, package, layers), layer_of(imp.target, package, layers)
        if low is not None and high is not None and high > low:
            out.append(f"{imp}: layer {layers[low][0]!r} imports layer {layers[high][0]!r} above it")
    return out


def private(found: list[Import]) -> list[str]:
    """Each ``from module import _name`` of another module's private name."""
    return [
        f"{imp}: a private name of {imp.target}"
        for imp in found
        if imp.name and imp.name.startswith("_") and not imp.name.startswith("__") and imp.source != imp.target
    ]


def _show(group: list[str], circle: list[Import]) -> str:
    path = " -> ".join([circle[0].source, *(imp.target for imp in circle)])
    among = f" (one of the circles among {', '.join(group)})" if len(group) > len(circle) else ""
    return path + among + "".join(f"\n    {imp}" for imp in circle)


# -- the framework ------------------------------------------------------------------------

MODULES = modules(ROOT / "framework", PACKAGE)
IMPORTS = imports(MODULES)


def test_every_module_has_a_layer():
    lost = [m for m in MODULES if layer_of(m, PACKAGE, LAYERS) is None]
    assert not lost, f"modules in no layer of LAYERS (tests/test_imports.py): {lost}"


def test_no_import_circles():
    found = cycles(IMPORTS)
    assert not found, "import circles:\n" + "\n".join(_show(*c) for c in found)


def test_no_upward_imports():
    found = upward(IMPORTS, PACKAGE, LAYERS)
    assert not found, "imports of a higher layer (see LAYERS):\n" + "\n".join(found)


def test_no_imports_of_private_names():
    found = private(IMPORTS)
    assert not found, "imports of another module's private names:\n" + "\n".join(found)


def test_no_module_over_400_lines():
    long = {m: n for m, p in MODULES.items() if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


# -- the checker itself, on a package made to break every rule ---------------------------


@pytest.fixture
def broken(tmp_path: Path) -> list[Import]:
    files = {
        "__init__.py": "",
        "low.py": "def f():\n    from pkg.high import g\n",  # lazy, and upward
        "high.py": "from pkg import low\n",
        "a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.b import B\n",
        "b.py": "from . import c\n",
        "c.py": "import pkg.a\nfrom pkg.low import _secret, __doc__\n",
        "sub/__init__.py": "from .leaf import x\n",
        "sub/leaf.py": "from ..low import f\n",
    }
    for name, text in files.items():
        (tmp_path / "pkg" / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "pkg" / name).write_text(textwrap.dedent(text))
    return imports(modules(tmp_path / "pkg", "pkg"))


def test_checker_reads_every_kind_of_import(broken):
    seen = {(imp.source, imp.target, imp.name) for imp in broken}
    assert ("pkg.low", "pkg.high", "g") in seen  # inside a function
    assert ("pkg.a", "pkg.b", "B") in seen  # under TYPE_CHECKING
    assert ("pkg.b", "pkg.c", None) in seen  # relative, a submodule
    assert ("pkg.sub", "pkg.sub.leaf", "x") in seen  # relative, from a package's __init__
    assert ("pkg.sub.leaf", "pkg.low", "f") in seen  # two levels up


def test_checker_finds_circles(broken):
    found = cycles(broken)
    shown = sorted(_show(*c).splitlines()[0] for c in found)
    assert shown == ["pkg.a -> pkg.b -> pkg.c -> pkg.a", "pkg.high -> pkg.low -> pkg.high"]
    assert "pkg.c (line 1): import pkg.a" in _show(*next(c for c in found if c[0] == ["pkg.a", "pkg.b", "pkg.c"]))


def test_checker_finds_upward_imports(broken):
    layers = (("bottom", ("low", "sub")), ("top", ("high", "a", "b", "c")))
    assert upward(broken, "pkg", layers) == [
        "pkg.low (line 2): from pkg.high import g: layer 'bottom' imports layer 'top' above it"
    ]
    assert layer_of("pkg.sub.leaf", "pkg", layers) == 0 and layer_of("pkg", "pkg", layers) is None


def test_checker_finds_private_names(broken):
    assert private(broken) == ["pkg.c (line 2): from pkg.low import _secret: a private name of pkg.low"]

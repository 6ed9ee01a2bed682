"""Layering, checked on the source with ``ast``: what may import what.

- ``framework/`` imports no plugin (``callosum.plugins``), not even lazily inside a
  function: the built-ins are loaded by name (``framework/plugins.py``), like any
  third-party plugin.
- Tasks and generic planners import nothing of the concrete body
  (``callosum.plugins.two_arm_planar``): they use the body's public interface
  (``callosum.framework.contracts.Body`` / ``TouchBody``). The planners that are numba
  code specialised to the body live in its package (``two_arm_planar.planners``).
- ``framework/`` writes no literal joint count (4) or sensor count (56) as a size: it
  asks the body (``body.n_joints``) or the arrays it is given.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"framework": "callosum.framework", "plugins": "callosum.plugins"}
BODY = "callosum.plugins.two_arm_planar"
# Folders whose modules must not reach into the body: they ask it (contracts.TouchBody).
BODY_FREE = ("plugins/tasks", "plugins/planners", "plugins/probes")
JOINTS, SENSORS = 4, 56


def _modules(folder: str) -> list[Path]:
    return sorted(p for p in (ROOT / folder).rglob("*.py") if "__pycache__" not in p.parts)


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = [PACKAGES[rel.parts[0]], *rel.parts[1:]]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, module: str | None = None) -> list[tuple[int, str]]:
    """(line, absolute module) of every import in the file, nested ones included;
    ``from a import b`` yields both ``a`` and ``a.b`` (b may be a module). Relative
    imports resolve against ``module``, the file's dotted name (default: from its path)."""
    tree = ast.parse(path.read_text(), str(path))
    package = (module or _module_name(path)).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            name = ".".join([*base, *(node.module.split(".") if node.module else [])])
            found.append((node.lineno, name))
            found += [(node.lineno, f"{name}.{alias.name}") for alias in node.names]
    return found


def _inside(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _offenders(folders: tuple[str, ...], package: str) -> list[str]:
    return sorted(
        {
            f"{path.relative_to(ROOT)}:{line}: {module}"
            for folder in folders
            for path in _modules(folder)
            for line, module in imports(path)
            if _inside(module, package)
        }
    )


def test_the_scanner_sees_lazy_and_relative_imports(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from callosum.plugins.two_arm_planar import body\n\nfrom .. import plugins\n")
    found = [m for _, m in imports(probe, "callosum.framework.drive.probe")]
    assert "callosum.plugins.two_arm_planar.body" in found
    assert "callosum.framework.plugins" in found  # `from .. import plugins` inside callosum.framework.drive
    assert "callosum.plugins" in [m for _, m in imports(probe, "callosum.framework.probe")]  # one level up


def test_framework_imports_no_plugin():
    assert _offenders(("framework",), "callosum.plugins") == []


@pytest.mark.parametrize("folder", BODY_FREE)
def test_tasks_and_generic_planners_import_no_body_internals(folder):
    assert _offenders((folder,), BODY) == []


def _is_size(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> bool:
    """Is this constant 4 used as the joint axis's size: the last entry of a shape tuple
    (n, …, 4), the last argument of ``reshape(…, 4)``, ``range(4)``, a slice ``[:4]``, or
    compared with ``.shape[-1]``? (A batch of 4 postures, ``(4, n_joints)``, is not.)"""
    parent = parents.get(node)
    if isinstance(parent, ast.Tuple) and len(parent.elts) >= 2 and parent.elts[-1] is node:
        return True
    if isinstance(parent, ast.Call):
        name = parent.func.attr if isinstance(parent.func, ast.Attribute) else getattr(parent.func, "id", "")
        if name == "range" and node in parent.args:
            return True
        if name == "reshape" and len(parent.args) >= 2 and parent.args[-1] is node:
            return True
    if isinstance(parent, ast.Slice) and parent.upper is node:
        return True
    if isinstance(parent, ast.Compare):
        return any(_last_axis(side) for side in (parent.left, *parent.comparators))
    return False


def _last_axis(node: ast.AST) -> bool:
    """``….shape[-1]``: the size of the joint axis."""
    return (
        isinstance(node, ast.Subscript)
        and isinstance(node.value, ast.Attribute)
        and node.value.attr == "shape"
        and ast.unparse(node.slice) == "-1"
    )


def literal_counts(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    hits = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Constant) or type(node.value) is not int:
            continue
        if node.value == SENSORS or (node.value == JOINTS and _is_size(node, parents)):
            hits.append((node.lineno, f"{path.name}:{node.lineno}: {ast.unparse(parents.get(node, node))}"))
    return [hit for _, hit in sorted(hits)]


def test_the_size_finder_sees_a_joint_axis(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(
        "a = np.full((n, T, 4), 0)\nb = q.reshape(-1, 4)\nc = check((4, j))\nd = x[:, :4]\n"
        "e = range(4)\nf = q.shape[-1] == 4\ng = 56\nh = np.full(4, 2)\n"
    )
    assert [hit.split(":")[1] for hit in literal_counts(probe)] == ["1", "2", "4", "5", "6", "7"]


def test_framework_has_no_literal_joint_or_sensor_count():
    assert [hit for path in _modules("framework") for hit in literal_counts(path)] == []

"""A griffe extension for the docs site (``extensions:`` of mkdocstrings in mkdocs.yml).

callosum's docstrings are written for ``help()`` and Sphinx-style readers: reST roles
(``:class:`Body```, ``:func:`~callosum.api.check_component```), double-backquoted
literals and ``::`` before literal blocks. mkdocstrings renders docstrings as Markdown,
where a role would show as ``:class:`` followed by code. This extension rewrites each
docstring of the loaded package, once, before it is rendered:

- a role becomes an optional cross-reference (``<autoref … optional>``): a link where
  the target is rendered somewhere on the site, plain code where it is not, never a
  warning; a relative target (``Component`` in ``callosum.api``) is qualified by the
  scopes around the docstring, ``~`` keeps the last part as the title and
  ``title <target>`` keeps the title;
- ``text::`` before a literal block becomes ``text:`` (the indented block stays a code
  block);
- the names of :mod:`callosum.api` that are values (``SAFE``, ``KINDS``, ``hookimpl`` …)
  get the docstrings the API gives them in ``callosum.api.DATA_DOCS``, where their
  targets have none; one that static analysis cannot follow to its definition (a
  tuple unpacking) becomes an attribute of ``callosum.api`` with its runtime value.

The source is never changed.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(class|func|data|mod|meth|attr|obj|exc|const):`(~?)([^`]+)`")
TITLED = re.compile(r"^(.*?)\s*<([^<>]+)>$")
LITERAL_BLOCK = re.compile(r"(\S)::[ \t]*$", re.M)
BARE_LITERAL = re.compile(r"^[ \t]*::[ \t]*$", re.M)


def qualify(target: str, obj: griffe.Object) -> str:
    """``target`` as a full path: as written when it is one, else under the innermost
    scope around ``obj`` that has its first part as a member."""
    if target.startswith("callosum.") or target == "callosum":
        return target
    head = target.split(".")[0]
    scope: Any = obj if (obj.is_module or obj.is_class) else obj.parent
    while scope is not None:
        try:
            if head in scope.members:
                return f"{scope.path}.{target}"
        except Exception:  # an alias that does not resolve: try the next scope
            pass
        scope = scope.parent
    return target


def _role(match: re.Match[str], obj: griffe.Object) -> str:
    role, tilde, text = match.groups()
    titled = TITLED.match(text)
    if titled:
        title, target = titled.group(1), titled.group(2)
    else:
        target = text
        title = target.rpartition(".")[2] if tilde else target
    identifier = qualify(target.lstrip("~"), obj)
    return f'<autoref identifier="{identifier}" optional><code>{title}</code></autoref>'


def to_markdown(text: str, obj: griffe.Object) -> str:
    text = ROLE.sub(lambda m: _role(m, obj), text)
    text = LITERAL_BLOCK.sub(r"\1:", text)
    return BARE_LITERAL.sub("", text)


class RestRoles(griffe.Extension):
    """Rewrites reST roles and literal-block markers as Markdown (see the module)."""

    def on_object(self, *, obj: griffe.Object, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        if obj.is_alias or obj.docstring is None:
            return
        obj.docstring.value = to_markdown(obj.docstring.value, obj)

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        if pkg.path != "callosum" or "api" not in pkg.members:
            return
        import callosum.api  # light: it imports no torch

        api = pkg.members["api"]
        for name, doc in callosum.api.DATA_DOCS.items():
            member = api.members.get(name)
            if member is None:
                continue
            try:
                target = member.final_target if member.is_alias else member
            except Exception:  # griffe does not follow it (``SAFE, NEAR, … = 0, 1, …``): the runtime value
                target = griffe.Attribute(name, value=repr(getattr(callosum.api, name)), lineno=member.alias_lineno)
                api.del_member(name)
                api.set_member(name, target)
            if target.docstring is None:
                target.docstring = griffe.Docstring(to_markdown(doc, api), parent=target)

"""A component's config reference, read from its pydantic model (``callosum plugins --docs``).

>>> from callosum.framework.plugin_docs import config_fields
>>> from callosum.framework.configs import RolloutConfig
>>> [(f.name, f.type, f.default, f.bounds) for f in config_fields(RolloutConfig)][0]
('eta', 'float', '1.0', '> 0')
"""

from __future__ import annotations

import inspect
import json
import re
import types
import typing
from dataclasses import dataclass
from collections.abc import Callable
from typing import Any, Literal, cast, get_args, get_origin

import annotated_types as at
from pydantic import BaseModel
from pydantic_core import PydanticUndefined

_BOUNDS = (
    (at.Gt, "gt", ">"),
    (at.Ge, "ge", "≥"),
    (at.Lt, "lt", "<"),
    (at.Le, "le", "≤"),
    (at.MinLen, "min_length", "length ≥"),
    (at.MaxLen, "max_length", "length ≤"),
    (at.MultipleOf, "multiple_of", "multiple of"),
)


@dataclass(frozen=True)
class FieldDoc:
    name: str  # dotted for fields of nested models
    type: str
    default: str
    bounds: str
    description: str


def config_fields(model: type[BaseModel], prefix: str = "") -> list[FieldDoc]:
    """Every field of ``model`` (and, dotted, of the models nested in it), in order."""
    out: list[FieldDoc] = []
    for name, field in model.model_fields.items():
        annotation = field.annotation
        bounds = _bounds(field.metadata) or _bounds(_inner_metadata(annotation))
        if field.is_required():
            default = "required"
        elif field.default_factory is not None:
            default = _show(cast(Callable[[], Any], field.default_factory)())  # no factory here takes the data
        else:
            default = _show(field.default)
        out.append(FieldDoc(prefix + name, _type_name(annotation), default, bounds, field.description or ""))
        nested = _nested_model(annotation)
        if nested is not None:
            out += config_fields(nested, f"{prefix}{name}.")
    return out


def component_rows(fields: list[FieldDoc]) -> list[tuple[str, str, str, str, str]]:
    return [(f.name, f.type, f.default, f.bounds, f.description) for f in fields]


def summary_of(model: type[BaseModel]) -> str:
    """The config model's own docstring (first paragraph), if it has one of its own."""
    doc = model.__dict__.get("__doc__")
    return inspect.cleandoc(doc).split("\n\n")[0].replace("\n", " ") if doc else ""


REFERENCE_START = (
    "<!-- reference: generated from callosum.api's docstrings (python -m callosum.framework.plugin_docs) -->"
)
REFERENCE_END = "<!-- reference: end -->"


def api_reference() -> str:
    """The reference table of ``docs/plugins.md``: every name of :mod:`callosum.api`, in
    its order, with the first paragraph of its docstring (for values:
    ``callosum.api.DATA_DOCS``)."""
    import callosum.api as api

    rows = ["| name | what it is |", "|---|---|"]
    for name in api.__all__:
        value = getattr(api, name)
        documented = inspect.isclass(value) or inspect.isroutine(value) or inspect.ismodule(value)
        doc = (inspect.getdoc(value) if documented else None) or api.DATA_DOCS.get(name, "")
        rows.append(f"| `{name}` | {_markdown(doc.split(chr(10) * 2)[0])} |")
    return "\n".join(rows) + "\n"


def _markdown(text: str) -> str:
    """One paragraph of reST-flavoured docstring as one line of a markdown table cell."""
    text = re.sub(r":(\w+):`(~?)([^`]+)`", _role, " ".join(text.split()))
    text = text.replace("``", "`")
    return text.replace("|", "\\|")


def _role(match: re.Match[str]) -> str:
    """A reST role as code: a module in full, an object without its module path
    (``~``: its last part alone)."""
    role, tilde, target = match.groups()
    if tilde:
        target = target.rpartition(".")[2]
    elif role != "mod":
        target = re.sub(r"^(?:[a-z_]\w*\.)+", "", target)
    return f"`{target}`"


def render_reference(doc: str) -> str:
    """``doc`` (the text of ``docs/plugins.md``) with its reference section regenerated."""
    head, found, rest = doc.partition(REFERENCE_START)
    if not found:
        raise ValueError(f"no line {REFERENCE_START!r} to put the reference after")
    _, found, tail = rest.partition(REFERENCE_END)
    if not found:
        raise ValueError(f"no line {REFERENCE_END!r} to end the reference")
    return f"{head}{REFERENCE_START}\n{api_reference()}{REFERENCE_END}{tail}"


def _show(value: Any) -> str:
    if value is PydanticUndefined:
        return "required"
    if isinstance(value, BaseModel):
        return "{…}"
    if isinstance(value, tuple):
        value = list(value)
    try:
        return json.dumps(value)
    except TypeError:
        return repr(value)


def _bounds(metadata: list[Any]) -> str:
    parts = []
    for item in metadata:
        for cls, attr, sign in _BOUNDS:
            if isinstance(item, cls):
                parts.append(f"{sign} {getattr(item, attr)}")
        for attr, sign in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤")):  # a FieldInfo inside a union
            if not isinstance(item, at.BaseMetadata) and getattr(item, attr, None) is not None:
                parts.append(f"{sign} {getattr(item, attr)}")
        for sub in getattr(item, "metadata", ()) if not isinstance(item, at.BaseMetadata) else ():
            parts.append(_bounds([sub]))
    return ", ".join(dict.fromkeys(p for p in parts if p))


def _inner_metadata(annotation: Any) -> list[Any]:
    """Constraints written inside an Optional, e.g. ``Annotated[int, Field(ge=2)] | None``."""
    found: list[Any] = []
    for arg in get_args(annotation):
        if hasattr(arg, "__metadata__"):
            found += list(arg.__metadata__)
    return found


def _nested_model(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if get_origin(annotation) in (typing.Union, types.UnionType):
        for arg in get_args(annotation):
            if isinstance(arg, type) and issubclass(arg, BaseModel):
                return arg
    return None


def _type_name(annotation: Any) -> str:
    if annotation is type(None):
        return "None"
    if hasattr(annotation, "__metadata__"):  # Annotated[...]
        return _type_name(get_args(annotation)[0])
    origin = get_origin(annotation)
    if origin is Literal:
        return " | ".join(json.dumps(a) for a in get_args(annotation))
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in get_args(annotation))
    if origin is not None:
        args = get_args(annotation)
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            return f"list[{_type_name(args[0])}]"
        name = {tuple: "list", list: "list", dict: "table"}.get(origin, getattr(origin, "__name__", str(origin)))
        return f"{name}[{', '.join(_type_name(a) for a in args)}]"
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return "table"
    return getattr(annotation, "__name__", str(annotation))


if __name__ == "__main__":  # regenerate the reference of docs/plugins.md in a source checkout
    import sys
    from pathlib import Path

    target = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "docs" / "plugins.md")
    target.write_text(render_reference(target.read_text()))

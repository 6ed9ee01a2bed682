"""Study errors: every problem in a file, each as ``FILE:LINE: dotted.key: message (got
VALUE)``, collected so that one pass reports them all; pydantic's errors translated to
that form, an unknown key's message listing the keys its table allows. A study that
extends others (``extends``) is checked as one composed study, and each problem is named
in the file that writes the value: :attr:`Errors.origins` maps the composed study's keys
to those files."""

from __future__ import annotations

import difflib
import re
from collections.abc import Callable, Sequence
from typing import Any, get_args

from pydantic import BaseModel, ValidationError

from callosum.framework.study.toml_lines import locate_line

Loc = tuple[str | int, ...]  # a location in the file or a run, as pydantic reports it
Problem = tuple[Loc, str, Any]  # (loc, message, input value)
MISSING = object()  # a problem's value when there is none to show


class StudyError(Exception):
    """A study file the user must fix; ``messages`` holds every problem, one per line."""

    def __init__(self, messages: list[str]) -> None:
        self.messages = messages
        super().__init__("\n".join(messages))


def validation_problems(exc: ValidationError, model: type[BaseModel], top: Sequence[str] = ()) -> list[Problem]:
    """A validation error's (loc, msg, input) problems; an unknown key's message lists the
    keys its table allows, closest to the one written first (``top``: keys the table
    allows besides the model's fields, e.g. a component's ``name``)."""
    found: list[Problem] = []
    for e in exc.errors():
        loc, msg = tuple(e["loc"]), e["msg"]
        if e["type"] == "extra_forbidden" and loc:
            allowed = _allowed_keys(model, loc[:-1])
            if allowed is not None:
                allowed = [*top, *allowed] if len(loc) == 1 else allowed
                close = difflib.get_close_matches(str(loc[-1]), allowed, n=len(allowed), cutoff=0.6)
                msg += f"; allowed keys: {', '.join(close + [k for k in allowed if k not in close])}"
        found.append((loc, msg, e["input"]))
    return found


def _allowed_keys(model: type[BaseModel], loc: Loc) -> list[str] | None:
    """The field names of the (nested) model at ``loc`` in ``model``, None if unknown."""
    for part in loc:
        if isinstance(part, int):
            continue  # an item of a list or tuple of models
        field = model.model_fields.get(str(part))
        inner = _model_in(field.annotation) if field is not None else None
        if inner is None:
            return None
        model = inner
    return list(model.model_fields)


def _model_in(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in get_args(annotation):
        if (found := _model_in(arg)) is not None:
            return found
    return None


class Errors:
    """Collects ``FILE:LINE: key: message (got VALUE)`` lines, each once, in line order:
    those of the file read first, then those of the files it extends, in reading order.

    File 0 is the study file itself; :meth:`add_file` adds the files it extends, and
    :attr:`origins` maps a key path of the composed study (strings; the deepest prefix
    written wins) to ``(file index, *location in that file)``. With no origins (a file
    that extends none) every location is in file 0, as written."""

    def __init__(self, path: str, text: str) -> None:
        self.path, self.text = path, text
        self.files: list[tuple[str, str]] = [(path, text)]  # (path as shown, text)
        self.origins: dict[tuple[str, ...], Loc] = {}
        self._found: dict[str, tuple[int, int]] = {}  # message -> (file, line)

    @property
    def messages(self) -> list[str]:
        return sorted(self._found, key=self._found.__getitem__)

    def add_file(self, path: str, text: str) -> int:
        """Register a file the study extends; its index, for :attr:`origins`."""
        self.files.append((path, text))
        return len(self.files) - 1

    def _emit(self, file: int, line: int, key: str, msg: str) -> None:
        self._found.setdefault(f"{self.files[file][0]}:{line}: {key}: {msg}", (file, line))

    def _origin(self, loc: Loc) -> tuple[int, Loc]:
        """The file and the location in it where the composed study's ``loc`` is written."""
        parts = tuple(map(str, loc))
        for n in range(len(parts), 0, -1):
            origin = self.origins.get(parts[:n])
            if origin is not None:
                return int(origin[0]), (*origin[1:], *loc[n:])
        return 0, loc

    def add(self, loc: Loc, msg: str, value: Any, file: int | None = None) -> None:
        """An error about the value written at location ``loc`` of the composed study, or,
        with ``file``, at ``loc`` in that file as written."""
        if value is not MISSING and not isinstance(value, (dict, list, tuple)):
            msg = f"{msg} (got {_show(value)})"
        if loc and loc[0] == "--set":  # a command-line override: no file line to name
            inner = ".".join(map(str, loc[2:]))  # where in the run, if not the key set itself
            shown = "" if inner in ("", str(loc[1]).partition("=")[0].strip()) else f"{inner}: "
            self._found.setdefault(f"--set {loc[1]}: {shown}{msg}", (0, 0))
            return
        if file is None:
            file, loc = self._origin(loc)
        self._emit(file, locate_line(self.files[file][1], loc), ".".join(map(str, loc)), msg)

    def add_all(self, errs: list[Problem], where: Callable[[Loc], Loc]) -> None:
        """Add (loc, msg, input) errors; ``where`` maps a loc to its file location."""
        for loc, msg, value in errs:
            self.add(where(loc), msg, value)

    def syntax(self, msg: str) -> None:
        match = re.search(r"at line (\d+)", msg)
        line = int(match.group(1)) if match else max(1, len(self.text.splitlines()))
        self._emit(0, line, "syntax", msg)

    def at(self, loc: Loc, msg: str, file: int | None = None) -> None:
        """A message about ``loc`` as a whole, with no value to show."""
        self.add(loc, msg, MISSING, file)


def _show(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str) and len(value) > 60:  # one line stays readable
        return f"{value[:40]!r}… ({len(value)} characters)"
    return repr(value) if isinstance(value, str) else str(value)

"""Where a key is written in a TOML file: tomllib parses values but reports no positions,
so study errors find their line with this scanner."""

from __future__ import annotations

import bisect
import itertools
import re
import tomllib
from collections.abc import Sequence

Keys = tuple[str, ...]  # a path of table keys


def locate_line(text: str, path: str | Sequence[str | int]) -> int:
    """The 1-based line where the deepest prefix of ``path`` is written in TOML ``text``.

    tomllib reports no positions, so this scans headers (``[a.b]``, ``[[runs]]`` entries
    counted from 0), ``key = value`` lines with bare, quoted and dotted keys, inline tables
    and arrays. A string ``path`` is split on dots; pass a sequence for keys that contain
    dots (``("sweep", "planner.eta")``). Returns 1 when nothing matches.
    """
    parts = tuple(str(p) for p in (path.split(".") if isinstance(path, str) else path))
    lines = _Scanner(text).scan()
    for n in range(len(parts), 0, -1):
        if parts[:n] in lines:
            return lines[parts[:n]]
    return 1


class _Scanner:
    """A forgiving TOML scanner recording the first line of every key path."""

    _BARE = re.compile(r"[A-Za-z0-9_-]+")
    _SCALAR = re.compile(r"[^,\]}#\n]*")

    def __init__(self, text: str) -> None:
        self.text, self.pos = text, 0
        self.newlines = [i for i, c in enumerate(text) if c == "\n"]
        self.lines: dict[Keys, int] = {}
        self.counts: dict[Keys, int] = {}

    @property
    def line(self) -> int:
        return bisect.bisect_left(self.newlines, self.pos) + 1

    def peek(self, n: int = 1) -> str:
        return self.text[self.pos : self.pos + n]

    def record(self, path: Keys, line: int) -> None:
        for n in range(1, len(path) + 1):
            self.lines.setdefault(path[:n], line)

    def skip(self, newlines: bool = False) -> None:
        while self.pos < len(self.text):
            c = self.text[self.pos]
            if c in " \t\r" or (newlines and c == "\n"):
                self.pos += 1
            elif c == "#":
                end = self.text.find("\n", self.pos)
                self.pos = len(self.text) if end < 0 else end
            else:
                return

    def next_line(self) -> None:
        end = self.text.find("\n", self.pos)
        self.pos = len(self.text) if end < 0 else end + 1

    def scan(self) -> dict[Keys, int]:
        prefix: Keys = ()
        while True:
            self.skip(newlines=True)
            if self.pos >= len(self.text):
                return self.lines
            start = self.pos
            try:
                if self.peek(2) == "[[":
                    prefix = self.header(array=True)
                elif self.peek() == "[":
                    prefix = self.header(array=False)
                else:
                    line, key = self.line, self.key()
                    self.skip()
                    if self.peek() != "=":
                        raise ValueError
                    self.pos += 1
                    self.record((*prefix, *key), line)
                    self.value((*prefix, *key))
            except (ValueError, IndexError):
                self.pos = start
            self.next_line()

    def header(self, array: bool) -> Keys:
        line = self.line
        self.pos += 2 if array else 1
        self.skip()
        parts = self.key()
        self.skip()
        close = "]]" if array else "]"
        if self.peek(len(close)) != close:
            raise ValueError
        self.pos += len(close)
        if not array:
            path = self.resolve(parts)
        else:
            table = (*self.resolve(parts[:-1]), parts[-1])
            index = self.counts.get(table, 0)
            self.counts[table] = index + 1
            path = (*table, str(index))
        self.record(path, line)
        return path

    def resolve(self, parts: Keys) -> Keys:
        """Map header key parts to a path, entering the latest entry of each table array."""
        out: list[str] = []
        for part in parts:
            out.append(part)
            if tuple(out) in self.counts:
                out.append(str(self.counts[tuple(out)] - 1))
        return tuple(out)

    def key(self) -> Keys:
        parts = [self.key_part()]
        self.skip()
        while self.peek() == ".":
            self.pos += 1
            self.skip()
            parts.append(self.key_part())
            self.skip()
        return tuple(parts)

    def key_part(self) -> str:
        if self.peek() in ("'", '"'):
            start = self.pos
            self.string()
            return tomllib.loads(f"k = {self.text[start : self.pos]}")["k"]
        match = self._BARE.match(self.text, self.pos)
        if not match:
            raise ValueError
        self.pos = match.end()
        return match.group()

    def string(self) -> None:
        quote = self.peek(3) if self.peek(3) in ('"""', "'''") else self.peek()
        self.pos += len(quote)
        while self.pos < len(self.text):
            if quote[0] == '"' and self.text[self.pos] == "\\":
                self.pos += 2
            elif self.text.startswith(quote, self.pos):
                self.pos += len(quote)
                while quote == '"""' and self.peek() == '"' or quote == "'''" and self.peek() == "'":
                    self.pos += 1  # up to two quotes may end a multi-line string
                return
            elif len(quote) == 1 and self.text[self.pos] == "\n":
                raise ValueError
            else:
                self.pos += 1
        raise ValueError

    def value(self, path: Keys) -> None:
        self.skip()
        c = self.peek()
        if c == "{":
            self.pos += 1
            while True:
                self.skip(newlines=True)
                if self.peek() in ("}", ""):
                    self.pos += 1
                    return
                line, key = self.line, self.key()
                self.skip()
                if self.peek() != "=":
                    raise ValueError
                self.pos += 1
                self.record((*path, *key), line)
                self.value((*path, *key))
                self.skip(newlines=True)
                if self.peek() == ",":
                    self.pos += 1
        elif c == "[":
            self.pos += 1
            for index in itertools.count():
                self.skip(newlines=True)
                if self.peek() in ("]", ""):
                    self.pos += 1
                    return
                self.record((*path, str(index)), self.line)
                self.value((*path, str(index)))
                self.skip(newlines=True)
                if self.peek() == ",":
                    self.pos += 1
        elif c in ("'", '"'):
            self.string()
        else:
            scalar = self._SCALAR.match(self.text, self.pos)
            assert scalar is not None  # the pattern matches the empty string
            end = scalar.end()
            if end == self.pos:
                raise ValueError
            self.pos = end

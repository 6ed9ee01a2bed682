"""From a study file's tables to each run's merged table: ``[defaults]`` deep-merged under
every ``[[runs]]`` entry over the study seed, each ``[sweep]`` value set in turn, and the
command line's ``--set`` overrides over everything.

Each merged value keeps its origin (``prov``) so an error about it names the file line
and dotted key where it was written, not where it ended up.
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Iterator, Sequence
from typing import Annotated, Any

from pydantic import Field, TypeAdapter, ValidationError

from callosum.framework.study.errors import Errors, Loc
from callosum.framework.study.spec import COMPONENT_FIELDS
from callosum.framework.study.toml_lines import Keys

Prov = dict[Keys, Loc]  # see "merge & provenance" below
Sweep = list[tuple[Keys, Loc, list[Any]]]  # (run path, file location, values)
Overrides = list[tuple[Keys, Loc, Any]]  # (run path, location ("--set", pair), value)

_SWEEP_VALUES = TypeAdapter(Annotated[list[Any], Field(min_length=1)])


def sweep_entries(sweep: Any, errors: Errors) -> Sweep:
    """Flatten ``[sweep]`` to (run path, file location, values); bare dotted keys
    (``planner.eta = [...]``) and quoted ones (``"planner.eta" = [...]``) both work."""
    if not isinstance(sweep, dict):
        return []
    entries = []
    for file_parts, values in _flatten(sweep):
        origin: Loc = ("sweep", *file_parts)
        try:
            _SWEEP_VALUES.validate_python(values)
        except ValidationError as exc:
            for err in exc.errors():
                errors.add(origin + tuple(err["loc"]), err["msg"], err["input"])
            continue
        run_path = tuple(part for key in file_parts for part in key.split("."))
        entries.append((run_path, origin, values))
    return entries


NETWORK_ONLY = ("training", "rollout")  # overrides under these skip runs without an architecture


def override_entries(overrides: Sequence[str], errors: Errors) -> Overrides:
    """``KEY=VALUE`` overrides as (run path, location ``("--set", pair)``, value)."""
    entries: Overrides = []
    for pair in overrides:
        key, sep, raw = pair.partition("=")
        parts = tuple(p.strip() for p in key.split("."))
        if not sep or not all(parts):
            errors.at(("--set", pair), "expected KEY=VALUE, KEY a dotted run key (e.g. training.epochs=5)")
            continue
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()  # a bare word: nf1, two-arm-planar
        entries.append((parts, ("--set", pair), value))
    return entries


def override(data: dict[str, Any], prov: Prov, parts: Keys, value: Any, origin: Loc) -> bool:
    """Set an override (its provenance: ``origin`` plus the path set); a component's new
    ``name`` replaces its whole table, since the other component's params would not fit
    (as in the file's own merge)."""
    if (
        len(parts) == 2
        and parts[0] in COMPONENT_FIELDS
        and parts[1] == "name"
        and isinstance(data.get(parts[0]), dict)
        and data[parts[0]].get("name") != value
    ):
        return set_path(data, prov, parts[:1], {"name": value}, (*origin, *parts[:1]))
    return set_path(data, prov, parts, value, (*origin, *parts))


def _flatten(table: dict[str, Any], prefix: Keys = ()) -> Iterator[tuple[Keys, Any]]:
    for key, value in table.items():
        if isinstance(value, dict):
            yield from _flatten(value, (*prefix, key))
        else:
            yield (*prefix, key), value


def site_name(site: Loc, sweep: Sweep, combo: tuple[Any, ...]) -> str:
    """``runs.1`` or, in a sweep, ``runs.1 (seed=0, planner.eta=0.5)``: for messages."""
    name = ".".join(map(str, site))
    if sweep:
        name += " (" + ", ".join(f"{'.'.join(p)}={v!r}" for (p, _, _), v in zip(sweep, combo)) + ")"
    return name


# ------------------------------------------------------------------ merge & provenance
#
# ``prov`` maps a node's path in the merged run to where that node is written in the file
# (a location for :func:`locate_line`, also the message's dotted key); an error at run path
# P is reported at prov[p] + P[len(p):] for the deepest prefix p of P that has an entry.


def _clear(prov: Prov, path: Keys) -> None:
    for p in [p for p in prov if p[: len(path)] == path]:
        del prov[p]


def _mark(value: Any, path: Keys, origin: Loc, prov: Prov) -> None:
    _clear(prov, path)
    prov[path] = origin
    if isinstance(value, dict):
        for key, item in value.items():
            _mark(item, (*path, key), (*origin, key), prov)


def merge(defaults: dict[str, Any], run: dict[str, Any], site: Loc, seed: Any) -> tuple[dict[str, Any], Prov]:
    """Deep-merge ``run`` over ``defaults`` over the study seed."""
    data: dict[str, Any] = {"seed": seed}
    prov: Prov = {("seed",): ("seed",)}
    _overlay(data, defaults, (), ("defaults",), prov)
    _overlay(data, run, (), site, prov)
    return data, prov


def _overlay(base: dict[str, Any], top: dict[str, Any], path: Keys, origin: Loc, prov: Prov) -> None:
    """Merge ``top`` into ``base``. A component table naming another component than the
    one below replaces it whole: the other component's params would not fit."""
    if path:
        prov[path] = origin
    for key, value in top.items():
        old = base.get(key)
        renamed = (
            not path
            and key in COMPONENT_FIELDS
            and isinstance(old, dict)
            and isinstance(value, dict)
            and value.get("name", old.get("name")) != old.get("name")
        )
        if isinstance(old, dict) and isinstance(value, dict) and not renamed:
            _overlay(old, value, (*path, key), (*origin, key), prov)
        else:
            base[key] = copy.deepcopy(value)
            _mark(value, (*path, key), (*origin, key), prov)


def set_path(data: dict[str, Any], prov: Prov, parts: Keys, value: Any, origin: Loc) -> bool:
    """Set a sweep value at ``parts``, creating tables on the way; False if blocked."""
    node = data
    for i, part in enumerate(parts[:-1]):
        if part not in node:
            node[part] = {}
            prov[parts[: i + 1]] = origin
        node = node[part]
        if not isinstance(node, dict):
            return False
    node[parts[-1]] = copy.deepcopy(value)
    _clear(prov, parts)
    prov[parts] = origin  # the sweep key names its value as a whole, tables included
    return True

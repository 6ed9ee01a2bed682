"""From a study file's tables to each run's merged table: the study it ``extends``
composed under it (:func:`extend`), ``[defaults]`` deep-merged under every ``[[runs]]``
entry over the study seed, each ``[sweep]`` value set in turn, and the command line's
``--set`` overrides over everything.

Each merged value keeps its origin (``prov``) so an error about it names the file line
and dotted key where it was written, not where it ended up; a composed study's origins
(:data:`Origins`) name the file too.
"""

from __future__ import annotations

import copy
import difflib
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


# ------------------------------------------------------------------ extends
#
# A study file may extend another (``extends = "../tables/table2.toml"``, relative to the
# extending file); :mod:`.load` reads the chain, this composes one file over its base:
#
# - top-level keys (``description``, ``seed``, ``device``, ``ensemble_seeds``, ``[executor]``,
#   ``[sweep]``, ``[reference]``) the file gives replace the base's whole; the others are inherited,
#   but never ``name``, which names the file's own runs in the database;
# - ``[defaults]`` is deep-merged over the base's as a run is over ``[defaults]``: tables
#   merge key by key, a component table naming another component replaces the base's;
# - each ``[[runs]]`` entry whose ``label`` is a base run's is merged over that run (each
#   base run of that label) the same way, in its place; the others are appended after the
#   base's runs, over the composed ``[defaults]``;
# - ``runs_only = [labels]`` keeps only the base runs of those labels (and the runs the
#   file overrides), in the base's order; without it every base run is kept.
#
# A value inherited from a base is located in the base, so its errors name that file.

EXTENDING = ("extends", "runs_only")  # keys of an extending file that compose, then go
Origins = dict[Keys, Loc]  # composed study key path -> (file index, *its location in that file)


def own_origins(raw: dict[str, Any], index: int) -> Origins:
    """Every table and value of one file's study, located in that file (``index``)."""
    origins: Origins = {}
    for key, value in raw.items():
        _mark_top(key, value, index, origins)
    return origins


def _mark_top(key: str, value: Any, index: int, origins: Origins) -> None:
    _mark(value, (key,), (index, key), origins)
    if key == "runs" and isinstance(value, list):  # entries are tables in a list
        for j, run in enumerate(value):
            _mark(run, ("runs", str(j)), (index, "runs", j), origins)


def _under(origins: Origins, prefix: Keys) -> Origins:
    """The origins below ``prefix`` (``prefix`` itself as ``()``), removed from ``origins``."""
    found = {p: o for p, o in origins.items() if p[: len(prefix)] == prefix}
    for p in found:
        del origins[p]
    return {p[len(prefix) :]: o for p, o in found.items()}


def extend(
    base: dict[str, Any], origins: Origins, top: dict[str, Any], index: int, errors: Errors, shown: str
) -> dict[str, Any]:
    """File ``index``'s study ``top`` over the composed study ``base`` (named ``shown`` in
    messages), ``origins`` updated in place; the rules are above."""
    out = {k: v for k, v in base.items() if k != "name"}
    _under(origins, ("name",))
    runs: Any = base.get("runs")
    merged = isinstance(runs, list) and isinstance(top.get("runs", []), list)  # else replaced, or kept
    for key, value in top.items():
        if key in EXTENDING or (key == "runs" and merged):
            continue
        if key == "defaults" and isinstance(out.get(key), dict) and isinstance(value, dict):
            local = _under(origins, (key,))
            _overlay(out[key], value, (), (index, key), local)
            origins.update({(key, *p): o for p, o in local.items()})
            origins[(key,)] = (index, key)
            continue
        out[key] = copy.deepcopy(value)
        _under(origins, (key,))
        _mark_top(key, value, index, origins)
    if merged:
        out["runs"] = _extend_runs(runs, origins, top, index, errors, shown)
    elif "runs_only" in top and not isinstance(runs, list):
        errors.at(("runs_only",), f"{shown} has no [[runs]] to pick from", file=index)
    return out


def _extend_runs(
    runs: list[Any], origins: Origins, top: dict[str, Any], index: int, errors: Errors, shown: str
) -> list[Any]:
    """The base's ``runs`` picked by ``runs_only``, overridden by label and added to."""
    labels = [run.get("label") if isinstance(run, dict) and isinstance(run.get("label"), str) else None for run in runs]
    only = top.get("runs_only")
    keep = [True] * len(runs)
    if only is not None:
        if not isinstance(only, list) or not all(isinstance(label, str) for label in only):
            errors.add(("runs_only",), f"expected a list of labels of {shown}'s runs", only, file=index)
        else:
            keep = [label in only for label in labels]
            known = [label for label in labels if label is not None]
            for n, label in enumerate(only):
                if label not in known:
                    close = difflib.get_close_matches(label, known, n=3, cutoff=0.6)
                    hint = (
                        f"did you mean {', '.join(map(repr, close))}?"
                        if close
                        else f"its labels: {', '.join(map(repr, known)) or 'none'}"
                    )
                    errors.add(("runs_only", n), f"{shown} has no run of this label ({hint})", label, file=index)
    local = {j: _under(origins, ("runs", str(j))) for j in range(len(runs))}
    added: list[tuple[Any, Origins]] = []
    for i, run in enumerate(top.get("runs", [])):
        site: Loc = (index, "runs", i)
        label = run.get("label") if isinstance(run, dict) else None
        matches = [j for j, known_label in enumerate(labels) if label is not None and known_label == label]
        for j in matches:
            _overlay(runs[j], run, (), site, local[j])
            local[j][()] = site
            keep[j] = True
        if not matches:
            mine: Origins = {}
            _mark(run, (), site, mine)
            added.append((copy.deepcopy(run), mine))
    out = [(run, local[j]) for j, run in enumerate(runs) if keep[j]] + added
    for k, (_, where) in enumerate(out):
        origins.update({("runs", str(k), *p): o for p, o in where.items()})
    if "runs" in top:
        origins[("runs",)] = (index, "runs")
    return [run for run, _ in out]

"""Study files: TOML validated by pydantic, expanded to fully resolved runs (DESIGN §10).

A study names components and their params, seeds and evaluation sizes; ``[defaults]`` is
deep-merged under every ``[[runs]]`` entry and ``[sweep]`` (dotted run keys → lists) expands
each run to the cartesian product. Every problem in a file is reported at once, each as
``FILE:LINE: dotted.key: message (got VALUE)``, the key and line being where the offending
value is written: a run's own table, ``[defaults]``, the top-level ``seed`` or the sweep key.
"""

from __future__ import annotations

import bisect
import copy
import difflib
import hashlib
import itertools
import json
import re
import tomllib
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from callosum.framework.components import Kind
from callosum.framework.configs import RolloutConfig, TrainingConfig
from callosum.framework.plugins import PluginError, Registry, registry as default_registry

COMPONENT_FIELDS: dict[str, Kind] = {
    "body": "body", "task": "task", "planner": "planner", "architecture": "architecture",
}
"""Run fields that name a component, mapped to the component kind they look up."""

Loc = tuple[str | int, ...]  # a location in the file or a run, as pydantic reports it
Keys = tuple[str, ...]  # a path of table keys in a merged run
Prov = dict[Keys, Loc]  # see "merge & provenance" below
Sweep = list[tuple[Keys, Loc, list[Any]]]  # (run path, file location, values)
Problem = tuple[Loc, str, Any]  # (loc, message, input value)
_MISSING = object()


class StudyError(Exception):
    """A study file the user must fix; ``messages`` holds every problem, one per line."""

    def __init__(self, messages: list[str]) -> None:
        self.messages = messages
        super().__init__("\n".join(messages))


class ComponentRef(BaseModel):
    """A component by name with its *full* params (defaults filled), JSON-able."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    params: dict[str, Any] = {}

    def table(self) -> dict[str, Any]:
        """The flat ``{name, **params}`` form used in study files and resolved configs."""
        return {"name": self.name, **self.params}


class EvaluationConfig(BaseModel):
    """How a run is evaluated: ``n`` test problems, ``record`` of them to the recording,
    optionally all of one ``subset`` of the task's problems, optionally with named
    blocks of the trained network lesioned (the training is shared with the intact run)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    n: Annotated[int, Field(strict=True, gt=0)] = 1000
    record: Annotated[int, Field(strict=True, ge=0)] = 20
    subset: str | None = Field(None, description="score only this kind of the task's problems "
                               "(e.g. the dual task's 'visual' or 'touch' half)")
    lesion: tuple[str, ...] | None = Field(None, description="connection blocks zeroed in the trained "
                                           "network before it is scored (e.g. the commissure)")
    stream: Literal["test", "tune"] = Field(
        "test", description="problem stream: 'test' for reported results, 'tune' for choosing recipes "
        "(the two never share a problem; docs/decisions.md)")
    budget_factor: Annotated[float, Field(gt=0)] = Field(
        2.0, description="network runs: each task's step budget is this × the planner's own steps on it "
        "plus budget_margin (DESIGN §7), at most rollout.max_steps")
    budget_margin: Annotated[int, Field(strict=True, ge=0)] = Field(20, description="steps added to the budget")
    strict: bool = Field(True, description="network runs: also score a second rollout under the task's strict "
                         "'reached' reading (metrics *_strict)")
    chain: Annotated[int, Field(strict=True, ge=2)] | None = Field(
        None, description="network runs: drive chains of this many consecutive problems (the task's "
        "continuous sampler), the network state never reset, scored movement by movement")


class RunSpec(BaseModel):
    """One fully resolved run of a study."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    label: str | None = None
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    body: ComponentRef
    task: ComponentRef
    planner: ComponentRef | None = None
    architecture: ComponentRef | None = None
    training: TrainingConfig | None = None
    rollout: RolloutConfig | None = None
    evaluation: EvaluationConfig = EvaluationConfig()
    probes: tuple[ComponentRef, ...] = Field((), description="probes run on the trained network; not part of "
                                             "the run's key (results are keyed by run and probe config)")

    @model_validator(mode="after")
    def _network_run(self) -> "RunSpec":
        """A run with an architecture trains it on its planner's trajectories: it needs
        the planner, and gets full training and rollout configs (defaults filled in, so
        they are part of the key); without one, those tables make no sense."""
        if self.architecture is None:
            for field in ("training", "rollout"):
                if getattr(self, field) is not None:
                    raise ValueError(f"'{field}' needs an 'architecture' to train and drive")
            if self.evaluation.lesion is not None:
                raise ValueError("'evaluation.lesion' needs an 'architecture': a planner has no blocks to lesion")
            return self
        if self.planner is None:
            raise ValueError("a network run needs a 'planner' to generate its teacher data")
        for field, default in (("training", TrainingConfig), ("rollout", RolloutConfig)):
            if getattr(self, field) is None:
                object.__setattr__(self, field, default())
        return self

    def resolved(self) -> dict[str, Any]:
        """The canonical config: every field but ``label``, components as flat tables.

        Unset optional components are omitted rather than ``null`` so that adding a new
        optional component field to :class:`RunSpec` leaves existing run keys unchanged.
        """
        out: dict[str, Any] = {}
        for field in type(self).model_fields:
            value = getattr(self, field)
            if field in ("label", "probes") or value is None:
                continue
            if isinstance(value, ComponentRef):
                out[field] = value.table()
            elif isinstance(value, BaseModel):  # unset options (None) omitted, as above
                out[field] = value.model_dump(mode="json", exclude_none=True)
            else:
                out[field] = value
        return out

    @property
    def key(self) -> str:
        """Hash of :meth:`resolved`. The label is excluded: it is a display name, and
        renaming a run must not make a finished run look new and run it again."""
        text = json.dumps(self.resolved(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @classmethod
    def from_resolved(cls, config: dict[str, Any], label: str | None = None) -> "RunSpec":
        """Rebuild a run from its stored :meth:`resolved` config (the inverse map)."""
        data: dict[str, Any] = {"label": label}
        for field, value in config.items():
            if field in COMPONENT_FIELDS:
                data[field] = ComponentRef(name=value["name"], params={k: v for k, v in value.items() if k != "name"})
            else:
                data[field] = value
        return cls.model_validate(data)

    def component(self, field: str, registry: Registry | None = None) -> Any:
        """Build the component named by ``field`` (e.g. ``"planner"``) from its params."""
        ref = getattr(self, field)
        if ref is None:
            raise ValueError(f"run {self.key} has no {field}")
        return (registry or default_registry()).get(COMPONENT_FIELDS[field], ref.name).build(ref.params)


class Study(BaseModel):
    """A validated study: its executor and its expanded runs, in deterministic order."""

    model_config = ConfigDict(frozen=True)

    name: str
    description: str = ""
    path: Path
    executor: ComponentRef
    runs: list[RunSpec]
    reference: dict[str, dict[str, float]] = {}


class _StudyFile(BaseModel):
    """The top-level shape of a study file; runs are validated separately, once expanded."""

    model_config = ConfigDict(extra="forbid")

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
    description: str = ""
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    executor: dict[str, Any] = {}
    defaults: dict[str, Any] = {}
    runs: list[dict[str, Any]] = []
    sweep: dict[str, Any] = {}
    reference: dict[str, dict[str, float]] = Field(
        default_factory=dict, description="published figures by run label, shown beside results")


_SWEEP_VALUES = TypeAdapter(Annotated[list[Any], Field(min_length=1)])


class _Named(BaseModel):
    model_config = ConfigDict(extra="allow")
    name: str


# --------------------------------------------------------------------------- loading


def load_study(path: str | Path, registry: Registry | None = None, overrides: Sequence[str] = ()) -> Study:
    """Read and validate a study file; raises :class:`StudyError` listing every problem.
    ``overrides`` are ``--set KEY=VALUE`` pairs (see :func:`parse_study`)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise StudyError([f"{path}: file not found"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError([f"{path}: cannot read: {exc}"]) from None
    return parse_study(text, path, registry, overrides)


def parse_study(text: str, path: str | Path, registry: Registry | None = None, overrides: Sequence[str] = ()) -> Study:
    """Validate study ``text`` (``path`` is used in messages); see :func:`load_study`.

    Each override ``"dotted.key=VALUE"`` (VALUE read as a TOML value, else as a bare
    string) is set in every run over everything the file says, sweeps included (a sweep
    of that key or below it is dropped); it is validated like the file, its errors named
    ``--set dotted.key=VALUE: message``, and it is part of the run's resolved config."""
    reg = registry or default_registry()
    errors = _Errors(str(path), text)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        errors.syntax(str(exc))
        raise StudyError(errors.messages) from None

    try:
        header = _StudyFile.model_validate(raw)
    except ValidationError as exc:
        header = None
        errors.add_all(_problems(exc, _StudyFile), lambda loc: loc)

    defaults = raw.get("defaults") if isinstance(raw.get("defaults"), dict) else {}
    runs = raw.get("runs") if isinstance(raw.get("runs"), list) else []
    seed = raw.get("seed", 0)
    sweep = _sweep_entries(raw.get("sweep"), errors)
    sets = _override_entries(overrides, errors)
    sweep = [e for e in sweep if not any(e[0][: len(parts)] == parts for parts, _, _ in sets)]

    executor: Any = raw.get("executor", {"name": "local"})
    if isinstance(executor, dict):  # otherwise the header reports it
        executor = _resolve_component("executor", executor, reg)
        if isinstance(executor, list):
            errors.add_all(executor, lambda loc: ("executor", *loc))

    specs: list[RunSpec] = []
    used: set[Loc] = set()  # overrides that some run took
    seen: dict[str, str] = {}  # run key -> name of the first run with it
    sites = [(("runs", i), run) for i, run in enumerate(runs) if isinstance(run, dict)]
    for site, run in sites or [(("defaults",), {})]:
        for combo in itertools.product(*(values for _, _, values in sweep)):
            data, prov = _merge(defaults, run, site, seed)
            for (parts, origin, _), value in zip(sweep, combo):
                if not _set_path(data, prov, parts, value, origin):
                    errors.at(origin, "cannot set a key inside a value that is not a table")
            for parts, origin, value in sets:
                if parts[0] in _NETWORK_ONLY and not data.get("architecture"):
                    continue  # a planner run has no training or rollout to override
                used.add(origin)
                if not _override(data, prov, parts, value, origin):
                    errors.at(origin, "cannot set a key inside a value that is not a table")
            spec = _resolve_run(data, prov, site, reg, errors)
            if spec is None:
                continue
            name = _site_name(site, sweep, combo)
            if spec.key in seen:
                errors.at(site, f"duplicate run: {name} has the same resolved config as "
                          f"{seen[spec.key]} (key {spec.key}){' after --set' if sets else ''}")
            else:
                seen[spec.key] = name
                specs.append(spec)

    for _, origin, _ in sets:
        if origin not in used:
            errors.at(origin, "no run of the study trains a network ('architecture'): nothing to override")
    if errors.messages:
        raise StudyError(errors.messages)
    assert header is not None and isinstance(executor, ComponentRef)
    return Study(
        name=header.name,
        description=header.description,
        reference=header.reference,
        path=Path(path),
        executor=executor,
        runs=specs,
    )


def _sweep_entries(sweep: Any, errors: _Errors) -> Sweep:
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


_NETWORK_ONLY = ("training", "rollout")  # overrides under these skip runs without an architecture


def _override_entries(overrides: Sequence[str], errors: _Errors) -> Sweep:
    """``KEY=VALUE`` overrides as (run path, location ``("--set", pair)``, value)."""
    entries = []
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


def _override(data: dict[str, Any], prov: Prov, parts: Keys, value: Any, origin: Loc) -> bool:
    """Set an override (its provenance: ``origin`` plus the path set); a component's new
    ``name`` replaces its whole table, since the other component's params would not fit
    (as in the file's own merge)."""
    if (len(parts) == 2 and parts[0] in COMPONENT_FIELDS and parts[1] == "name"
            and isinstance(data.get(parts[0]), dict) and data[parts[0]].get("name") != value):
        return _set_path(data, prov, parts[:1], {"name": value}, (*origin, *parts[:1]))
    return _set_path(data, prov, parts, value, (*origin, *parts))


def _flatten(table: dict[str, Any], prefix: Keys = ()) -> Iterator[tuple[Keys, Any]]:
    for key, value in table.items():
        if isinstance(value, dict):
            yield from _flatten(value, (*prefix, key))
        else:
            yield (*prefix, key), value


def _site_name(site: Loc, sweep: Sweep, combo: tuple[Any, ...]) -> str:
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


def _merge(defaults: dict[str, Any], run: dict[str, Any], site: Loc, seed: Any) -> tuple[dict[str, Any], Prov]:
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
            not path and key in COMPONENT_FIELDS and isinstance(old, dict) and isinstance(value, dict)
            and value.get("name", old.get("name")) != old.get("name")
        )
        if isinstance(old, dict) and isinstance(value, dict) and not renamed:
            _overlay(old, value, (*path, key), (*origin, key), prov)
        else:
            base[key] = copy.deepcopy(value)
            _mark(value, (*path, key), (*origin, key), prov)


def _set_path(data: dict[str, Any], prov: Prov, parts: Keys, value: Any, origin: Loc) -> bool:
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


# --------------------------------------------------------------------- resolution


def _resolve_component(kind: Kind, table: dict[str, Any], reg: Registry) -> ComponentRef | list[Problem]:
    """A :class:`ComponentRef` with full params, or the (loc, msg, input) errors."""
    try:
        name = _Named.model_validate(table).name
    except ValidationError as exc:
        return [(tuple(e["loc"]), e["msg"], e["input"]) for e in exc.errors()]
    try:
        component = reg.get(kind, name)
    except PluginError as exc:
        return [(("name",), str(exc), name)]
    params = {k: v for k, v in table.items() if k != "name"}
    try:
        config = component.config(**params)
    except ValidationError as exc:
        return _problems(exc, component.config, top=("name",))
    return ComponentRef(name=name, params=config.model_dump(mode="json"))


def _resolve_run(data: dict[str, Any], prov: Prov, site: Loc, reg: Registry, errors: _Errors) -> RunSpec | None:
    """Resolve components, validate the run; errors go to ``errors`` and give None."""
    failed = False

    def where(loc: Loc) -> Loc:
        path = tuple(map(str, loc))
        for n in range(len(path), 0, -1):
            if path[:n] in prov:
                origin = prov[path[:n]]
                return origin if origin[0] == "sweep" else (*origin, *loc[n:])
        return (*site, *loc)

    for field, kind in COMPONENT_FIELDS.items():
        if not isinstance(data.get(field), dict):
            continue  # missing or not a table: the run model reports it
        ref = _resolve_component(kind, data[field], reg)
        if isinstance(ref, list):
            errors.add_all([((field, *loc), msg, value) for loc, msg, value in ref], where)
            data[field] = ComponentRef(name=str(data[field].get("name")))
            failed = True
        else:
            data[field] = ref
    failed = _resolve_probes(data, reg, errors, where) or failed
    if not failed:
        problems = _network_options(data, reg) + _probe_fits(data, reg)
        errors.add_all(problems, where)
        failed = bool(problems)
    try:
        spec = RunSpec.model_validate(data)
    except ValidationError as exc:
        errors.add_all(_problems(exc, RunSpec), where)
        return None
    return None if failed else spec


def _network_options(data: dict[str, Any], reg: Registry) -> list[Problem]:
    """Options that depend on the components: recurrent architectures train through
    time (``training.sequence`` filled with defaults, so it is part of the key) and
    others cannot; ``evaluation.lesion`` names blocks the network has;
    ``evaluation.subset`` is one the task defines."""
    arch, training, evaluation = (data.get(k) for k in ("architecture", "training", "evaluation"))
    evaluation = evaluation if isinstance(evaluation, dict) else {}
    found: list[Problem] = []
    if isinstance(arch, ComponentRef):
        builder = reg.get("architecture", arch.name).build(arch.params)
        recurrent = getattr(builder, "recurrent", False)
        if recurrent and (training is None or isinstance(training, dict)):
            data["training"] = {"sequence": {}, **(training or {})}
        elif isinstance(training, dict) and training.get("sequence") is not None and not recurrent:
            found.append((("training", "sequence"), f"architecture {arch.name!r} is not recurrent: it trains on "
                          "(input, output) pairs, not sequences", _MISSING))
        if isinstance(evaluation.get("lesion"), list):
            found += _unknown_blocks(builder, arch.name, evaluation["lesion"], data, reg)
    if evaluation.get("subset") is not None and isinstance(data.get("task"), ComponentRef):
        task = data["task"]
        subsets = getattr(reg.get("task", task.name).build(task.params), "subsets", {})
        if evaluation["subset"] not in subsets:
            known = ", ".join(map(repr, subsets)) or "none"
            found.append((("evaluation", "subset"), f"task {task.name!r} has no subset of that name "
                          f"(subsets: {known})", evaluation["subset"]))
    return found


def _resolve_probes(data: dict[str, Any], reg: Registry, errors: _Errors, where: Callable[[Loc], Loc]) -> bool:
    """Resolve the run's ``probes`` list in place; True if any entry is wrong."""
    entries = data.get("probes")
    if not isinstance(entries, list):
        return False  # absent, or not a list: the run model reports it
    refs, failed = [], False
    for i, entry in enumerate(entries):
        ref = _resolve_component("probe", entry, reg) if isinstance(entry, dict) else entry
        if isinstance(ref, list):
            errors.add_all([(("probes", i, *loc), msg, value) for loc, msg, value in ref], where)
            failed = True
        else:
            refs.append(ref)
    data["probes"] = [] if failed else refs
    return failed


def _probe_fits(data: dict[str, Any], reg: Registry) -> list[Problem]:
    """Probes that cannot run on this run (no network; a recurrent-only probe on a
    feedforward net; fields the task has no input for): the probe's own ``unfit``."""
    probes = [p for p in data.get("probes") or () if isinstance(p, ComponentRef)]
    if not probes:
        return []
    arch, body, task = (data.get(k) for k in ("architecture", "body", "task"))
    if not isinstance(arch, ComponentRef):
        return [(("probes", i, "name"), f"probe {p.name!r} needs a trained network: this run has no "
                 "'architecture'", p.name) for i, p in enumerate(probes)]
    if not (isinstance(body, ComponentRef) and isinstance(task, ComponentRef)):
        return []
    from callosum.framework.probes import RunShape

    built_task = reg.get("task", task.name).build(task.params)
    joints = reg.get("body", body.name).build(body.params).n_joints
    shape = RunShape(built_task, reg.get("architecture", arch.name).build(arch.params).build(
        built_task.n_inputs, joints, built_task, 1.0))
    found: list[Problem] = []
    for i, p in enumerate(probes):
        reason = reg.get("probe", p.name).build(p.params).unfit(shape)
        if reason:
            found.append((("probes", i, "name"), f"probe {p.name!r} does not fit this run: {reason}", p.name))
    return found


def _unknown_blocks(builder: Any, arch: str, names: list[Any], data: dict[str, Any], reg: Registry) -> list[Problem]:
    """Lesioned block names the run's network does not have (it is built to check)."""
    body, task = data.get("body"), data.get("task")
    if not (isinstance(body, ComponentRef) and isinstance(task, ComponentRef)):
        return []
    built_task = reg.get("task", task.name).build(task.params)
    joints = reg.get("body", body.name).build(body.params).n_joints
    blocks = builder.build(built_task.n_inputs, joints, built_task, 1.0).blocks
    return [(("evaluation", "lesion"), f"architecture {arch!r} has no block {name!r} (blocks: {', '.join(blocks)})",
             name) for name in names if name not in blocks]


# ------------------------------------------------------------------------ messages


def _problems(exc: ValidationError, model: type[BaseModel], top: Sequence[str] = ()) -> list[Problem]:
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


class _Errors:
    """Collects ``FILE:LINE: key: message (got VALUE)`` lines, each once, in line order."""

    def __init__(self, path: str, text: str) -> None:
        self.path, self.text = path, text
        self._found: dict[str, int] = {}  # message -> line

    @property
    def messages(self) -> list[str]:
        return sorted(self._found, key=self._found.__getitem__)

    def _emit(self, line: int, key: str, msg: str) -> None:
        self._found.setdefault(f"{self.path}:{line}: {key}: {msg}", line)

    def add(self, loc: Loc, msg: str, value: Any) -> None:
        """An error about the value written at file location ``loc``."""
        if value is not _MISSING and not isinstance(value, (dict, list, tuple)):
            msg = f"{msg} (got {_show(value)})"
        if loc and loc[0] == "--set":  # a command-line override: no file line to name
            inner = ".".join(map(str, loc[2:]))  # where in the run, if not the key set itself
            shown = "" if inner in ("", str(loc[1]).partition("=")[0].strip()) else f"{inner}: "
            self._found.setdefault(f"--set {loc[1]}: {shown}{msg}", 0)
            return
        self._emit(locate_line(self.text, loc), ".".join(map(str, loc)), msg)

    def add_all(self, errs: list[Problem], where: Callable[[Loc], Loc]) -> None:
        """Add (loc, msg, input) errors; ``where`` maps a loc to its file location."""
        for loc, msg, value in errs:
            self.add(where(loc), msg, value)

    def pydantic(self, exc: ValidationError) -> None:
        for err in exc.errors():
            self.add(tuple(err["loc"]), err["msg"], err["input"])

    def syntax(self, msg: str) -> None:
        match = re.search(r"at line (\d+)", msg)
        line = int(match.group(1)) if match else max(1, len(self.text.splitlines()))
        self._emit(line, "syntax", msg)

    def at(self, loc: Loc, msg: str) -> None:
        """A message about ``loc`` as a whole, with no value to show."""
        self.add(loc, msg, _MISSING)


def _show(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, str) else str(value)


# ------------------------------------------------------------------------- locator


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
            return tomllib.loads(f"k = {self.text[start:self.pos]}")["k"]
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
            end = self._SCALAR.match(self.text, self.pos).end()
            if end == self.pos:
                raise ValueError
            self.pos = end

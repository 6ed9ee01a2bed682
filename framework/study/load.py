"""Reading a study: the files it ``extends`` composed under it (:func:`compose`), the
top-level shape, then each run expanded (:mod:`.expand`), resolved against the plugins
(:mod:`.checks`) and de-duplicated by key, every problem collected (:mod:`.errors`)
before one :class:`StudyError` reports them all.

``extends = "PATH"`` (relative to the extending file) names the study a file builds on;
:mod:`.expand` says how the two compose, ``runs_only`` included. A file that cannot be
extended (no such file, not readable, not TOML, ``extends`` not a string, a cycle) is
one error line at the ``extends`` that names it, naming that file."""

from __future__ import annotations

import difflib
import itertools
import os
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Any, NoReturn

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator
from pydantic_core import PydanticCustomError

from callosum.framework.plugins import Registry, registry as default_registry
from callosum.framework.study.checks import resolve_component, resolve_run
from callosum.framework.study.errors import MISSING, Errors, Loc, Problem, StudyError, validation_problems
from callosum.framework.study.expand import (
    EXTENDING,
    NETWORK_ONLY,
    extend,
    merge,
    override,
    override_entries,
    own_origins,
    set_path,
    site_name,
    sweep_entries,
)
from callosum.framework.study.names import Baseline, name_problem
from callosum.framework.study.spec import DEVICE_PATTERN, ComponentRef, RunSpec, Study
from callosum.framework.study.tune import run_problems, stream_problem, tune_spec


def _baseline(text: str) -> str:
    """A baseline as written (:class:`~callosum.framework.study.names.Baseline`), its form checked."""
    try:
        Baseline.parse(text)
    except ValueError as exc:
        raise PydanticCustomError("baseline", str(exc)) from None
    return text


class _StudyFile(BaseModel):
    """The top-level shape of a study file; runs are validated separately, once expanded."""

    model_config = ConfigDict(extra="forbid")

    name: str
    description: str = ""
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    executor: dict[str, Any] = {}
    defaults: dict[str, Any] = {}
    runs: list[dict[str, Any]] = []
    sweep: dict[str, Any] = {}
    reference: dict[str, dict[str, float]] = Field(
        default_factory=dict, description="published figures by run label, shown beside results"
    )
    baselines: list[Annotated[str, AfterValidator(_baseline)]] = Field(
        default_factory=list, description="reference runs shown beside the study's: STUDY or STUDY:LABEL"
    )
    device: Annotated[str, Field(pattern=DEVICE_PATTERN)] = Field(
        "cpu", description="where networks train: 'cpu' (default) or 'cuda' / 'cuda:N' (a GPU; never required)"
    )
    ensemble_seeds: Annotated[int, Field(strict=True, ge=1)] | None = Field(
        None,
        description="at most this many seeds of a row train as one ensemble (default: the whole row); "
        "parts of a row train in parallel on the executor's workers, each seed's network the same",
    )
    tune: dict[str, Any] | None = Field(None, description="the recipe search `callosum tune` runs (:mod:`.tune`)")

    @field_validator("name")
    @classmethod
    def _study_name(cls, name: str) -> str:
        """One safe folder name, the same rule on every database (:mod:`.names`)."""
        problem = name_problem(name)
        if problem is not None:
            raise PydanticCustomError("study_name", problem)
        return name


def compose(raw: dict[str, Any], path: Path, errors: Errors) -> dict[str, Any]:
    """Study file ``raw`` (file 0 of ``errors``) over the chain of studies it extends, as
    one study; ``errors.origins`` then locates its keys in their files. A file that
    extends none is returned as it is (with no origins: every key is where it is written).
    Raises :class:`StudyError`, one line, on a file that cannot be extended."""
    composed, origins = _composed(raw, path, 0, errors, (path.resolve(),))
    if "extends" in raw:
        errors.origins = origins
    return composed


def _composed(
    raw: dict[str, Any], path: Path, index: int, errors: Errors, chain: tuple[Path, ...]
) -> tuple[dict[str, Any], dict[tuple[str, ...], Loc]]:
    """File ``index``'s study over those it extends, and where each key is written."""
    if "extends" not in raw:
        if "runs_only" in raw:
            errors.at(("runs_only",), "picks runs of the study that 'extends' names, and this file extends none", index)
        raw = {k: v for k, v in raw.items() if k not in EXTENDING}
        return raw, own_origins(raw, index)
    ref = raw["extends"]
    if not isinstance(ref, str) or not ref.strip():
        _refuse(errors, index, "expected the path of the study file this one extends, relative to this file", ref)
    base = path.parent / ref
    shown = os.path.normpath(base)
    if base.resolve() in chain:
        cycle = " -> ".join([*(shown_path for shown_path, _ in errors.files), shown])
        _refuse(errors, index, f"a cycle: {cycle}")
    try:
        text = base.read_text(encoding="utf-8")
    except FileNotFoundError:
        _refuse(errors, index, f"no study file {shown}")
    except (OSError, UnicodeDecodeError) as exc:
        _refuse(errors, index, f"cannot read {shown}: {getattr(exc, 'strerror', None) or exc}")
    try:
        base_raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        _refuse(errors, index, f"{shown} is not valid TOML: {exc}")
    composed, origins = _composed(base_raw, base, errors.add_file(shown, text), errors, (*chain, base.resolve()))
    return extend(composed, origins, raw, index, errors, shown), origins


def _refuse(errors: Errors, index: int, msg: str, value: Any = MISSING) -> NoReturn:
    """One error line at file ``index``'s ``extends``, and no other."""
    one = Errors(*errors.files[index])
    one.add(("extends",), msg, value)
    raise StudyError(one.messages)


def _header_problems(exc: ValidationError) -> list[Problem]:
    """The file's shape problems; an unknown top-level key close to ``extends`` or
    ``runs_only`` names them first among the allowed keys (which list the model's fields)."""
    found = []
    for loc, msg, value in validation_problems(exc, _StudyFile):
        close = difflib.get_close_matches(str(loc[-1]), EXTENDING, cutoff=0.6) if len(loc) == 1 else []
        if close and "; allowed keys: " in msg:
            msg = msg.replace("; allowed keys: ", f"; allowed keys: {', '.join(close)}, ", 1)
        found.append((loc, msg, value))
    return found


def study_header(path: str | Path) -> _StudyFile:
    """The top level of study file ``path`` (over the files it extends): name,
    description, reference figures, baselines; its runs neither expanded nor checked.
    Raises :class:`StudyError`."""
    try:
        text = Path(path).read_text(encoding="utf-8")
        raw = tomllib.loads(text)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise StudyError([f"{path}: {exc}"]) from None
    errors = Errors(str(path), text)
    raw = compose(raw, Path(path), errors)
    try:
        return _StudyFile.model_validate(raw)
    except ValidationError as exc:
        errors.add_all(_header_problems(exc), lambda loc: loc)
        raise StudyError(errors.messages) from None


BaselineCheck = Callable[[list[Baseline]], list[tuple[int | None, str]]]
"""Why each baseline names no reference runs: (its index, or None for all of them, and
why); the store's :func:`~callosum.framework.store.sources.baseline_problems` checks them
against the reference bundle."""


def _check_baselines(baselines: list[str], check: BaselineCheck, errors: Errors) -> None:
    for index, problem in check([Baseline.parse(b) for b in baselines]):
        errors.at(("baselines",) if index is None else ("baselines", index), problem)


def load_study(
    path: str | Path,
    registry: Registry | None = None,
    overrides: Sequence[str] = (),
    trust_scheduler: bool = False,
    check_baselines: BaselineCheck | None = None,
) -> Study:
    """Read and validate a study file; raises :class:`StudyError` listing every problem.
    ``overrides`` are ``--set KEY=VALUE`` pairs, ``trust_scheduler`` is
    ``--trust-scheduler``, ``check_baselines`` checks the ``baselines`` against the
    reference bundle (see :func:`parse_study`)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise StudyError([f"{path}: file not found"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError([f"{path}: cannot read: {exc}"]) from None
    return parse_study(text, path, registry, overrides, trust_scheduler, check_baselines)


def _trusting(executor: dict[str, Any], reg: Registry) -> dict[str, Any]:
    """``executor`` with ``trusted = true`` when its component's config has that field."""
    name = executor.get("name")
    if not isinstance(name, str) or ("executor", name) not in reg.entries:
        return executor  # the component's resolution reports it
    fields = reg.get("executor", name).config.model_fields
    return {**executor, "trusted": True} if "trusted" in fields else executor


def parse_study(
    text: str,
    path: str | Path,
    registry: Registry | None = None,
    overrides: Sequence[str] = (),
    trust_scheduler: bool = False,
    check_baselines: BaselineCheck | None = None,
) -> Study:
    """Validate study ``text`` (``path`` is used in messages); see :func:`load_study`.

    Each override ``"dotted.key=VALUE"`` (VALUE read as a TOML value, else as a bare
    string) is set in every run over everything the file says, sweeps included (a sweep
    of that key or below it is dropped); it is validated like the file, its errors named
    ``--set dotted.key=VALUE: message``, and it is part of the run's resolved config.

    ``trust_scheduler`` sets ``trusted = true`` in the ``[executor]`` table of an executor
    whose config has that field (``dask``: a scheduler that is not loopback).

    ``baselines`` (``["table1", "table1:posture-to-posture"]``: reference runs shown beside
    the study's) are checked for their form here, and, given ``check_baselines`` (the
    command line passes the store's), against the reference bundle: each problem one
    located line."""
    reg = registry or default_registry()
    errors = Errors(str(path), text)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        errors.syntax(str(exc))
        raise StudyError(errors.messages) from None
    raw = compose(raw, Path(path), errors)

    try:
        header = _StudyFile.model_validate(raw)
    except ValidationError as exc:
        header = None
        errors.add_all(_header_problems(exc), lambda loc: loc)

    tune = tune_spec(raw["tune"], errors) if "tune" in raw else None
    if header is not None and header.baselines and check_baselines is not None:
        _check_baselines(header.baselines, check_baselines, errors)
    defaults: dict[str, Any] = raw["defaults"] if isinstance(raw.get("defaults"), dict) else {}
    runs: list[Any] = raw["runs"] if isinstance(raw.get("runs"), list) else []
    seed = raw.get("seed", 0)
    sweep = sweep_entries(raw.get("sweep"), errors)
    sets = override_entries(overrides, errors)
    sweep = [e for e in sweep if not any(e[0][: len(parts)] == parts for parts, _, _ in sets)]

    executor: Any = raw.get("executor", {"name": "local"})
    if isinstance(executor, dict):  # otherwise the header reports it
        if trust_scheduler:
            executor = _trusting(executor, reg)
        executor = resolve_component("executor", executor, reg)
        if isinstance(executor, list):
            errors.add_all(executor, lambda loc: ("executor", *loc))

    specs: list[RunSpec] = []
    used: set[Loc] = set()  # overrides that some run took
    seen: dict[str, str] = {}  # run key -> name of the first run with it
    sites: list[tuple[Loc, dict[str, Any]]] = [
        (("runs", i), run) for i, run in enumerate(runs) if isinstance(run, dict)
    ]
    for site, run in sites or [(("defaults",), {})]:
        for combo in itertools.product(*(values for _, _, values in sweep)):
            data, prov = merge(defaults, run, site, seed)
            for (parts, origin, _), value in zip(sweep, combo):
                if not set_path(data, prov, parts, value, origin):
                    errors.at(origin, "cannot set a key inside a value that is not a table")
            for parts, origin, value in sets:
                if parts[0] in NETWORK_ONLY and not data.get("architecture"):
                    continue  # a planner run has no training or rollout to override
                if parts[0] == "training" and data.get("trainer"):
                    continue  # nor has a run its trainer trains an imitation config
                used.add(origin)
                if not override(data, prov, parts, value, origin):
                    errors.at(origin, "cannot set a key inside a value that is not a table")
            if "tune" in raw and (refused := stream_problem(data, prov)) is not None:
                errors.add(*refused)  # a search never scores on the test stream
            spec = resolve_run(data, prov, site, reg, errors)
            if spec is None:
                continue
            name = site_name(site, sweep, combo)
            if spec.key in seen:
                errors.at(
                    site,
                    f"duplicate run: {name} has the same resolved config as "
                    f"{seen[spec.key]} (key {spec.key}){' after --set' if sets else ''}",
                )
            else:
                seen[spec.key] = name
                specs.append(spec)

    for _, origin, _ in sets:
        if origin not in used:
            errors.at(origin, "no run of the study trains a network ('architecture'): nothing to override")
    if tune is not None:
        run_problems(tune, [spec.label for spec in specs], errors)
    if errors.messages:
        raise StudyError(errors.messages)
    assert header is not None and isinstance(executor, ComponentRef)
    return Study(
        name=header.name,
        description=header.description,
        reference=header.reference,
        baselines=header.baselines,
        device=header.device,
        ensemble_seeds=header.ensemble_seeds,
        path=Path(path),
        executor=executor,
        runs=specs,
        tune=tune,
    )

"""Reading a study: the file's top-level shape, then each run expanded (:mod:`.expand`),
resolved against the plugins (:mod:`.checks`) and de-duplicated by key, every problem
collected (:mod:`.errors`) before one :class:`StudyError` reports them all."""

from __future__ import annotations

import itertools
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from pydantic_core import PydanticCustomError

from callosum.framework.plugins import Registry, registry as default_registry
from callosum.framework.study.checks import resolve_component, resolve_run
from callosum.framework.study.errors import Errors, Loc, StudyError, validation_problems
from callosum.framework.study.expand import (
    NETWORK_ONLY,
    merge,
    override,
    override_entries,
    set_path,
    site_name,
    sweep_entries,
)
from callosum.framework.study.names import name_problem
from callosum.framework.study.spec import ComponentRef, RunSpec, Study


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

    @field_validator("name")
    @classmethod
    def _study_name(cls, name: str) -> str:
        """One safe folder name, the same rule on every database (:mod:`.names`)."""
        problem = name_problem(name)
        if problem is not None:
            raise PydanticCustomError("study_name", problem)
        return name


def load_study(
    path: str | Path, registry: Registry | None = None, overrides: Sequence[str] = (), trust_scheduler: bool = False
) -> Study:
    """Read and validate a study file; raises :class:`StudyError` listing every problem.
    ``overrides`` are ``--set KEY=VALUE`` pairs, ``trust_scheduler`` is
    ``--trust-scheduler`` (see :func:`parse_study`)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise StudyError([f"{path}: file not found"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError([f"{path}: cannot read: {exc}"]) from None
    return parse_study(text, path, registry, overrides, trust_scheduler)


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
) -> Study:
    """Validate study ``text`` (``path`` is used in messages); see :func:`load_study`.

    Each override ``"dotted.key=VALUE"`` (VALUE read as a TOML value, else as a bare
    string) is set in every run over everything the file says, sweeps included (a sweep
    of that key or below it is dropped); it is validated like the file, its errors named
    ``--set dotted.key=VALUE: message``, and it is part of the run's resolved config.

    ``trust_scheduler`` sets ``trusted = true`` in the ``[executor]`` table of an executor
    whose config has that field (``dask``: a scheduler that is not loopback)."""
    reg = registry or default_registry()
    errors = Errors(str(path), text)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        errors.syntax(str(exc))
        raise StudyError(errors.messages) from None

    try:
        header = _StudyFile.model_validate(raw)
    except ValidationError as exc:
        header = None
        errors.add_all(validation_problems(exc, _StudyFile), lambda loc: loc)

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
                used.add(origin)
                if not override(data, prov, parts, value, origin):
                    errors.at(origin, "cannot set a key inside a value that is not a table")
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

"""Checks that need the components themselves: each component table resolved against the
registry (name known, params valid, defaults filled), then the options that depend on
which components a run has (a recurrent architecture's sequences, the lesioned blocks,
the task's subsets, which probes fit), and finally the run model.

Nothing here trains or drives anything; the one network built is for probes' ``unfit``
and for an architecture that cannot name its blocks without building one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from callosum.framework.components import NULLS, Kind
from callosum.framework.contracts import NamedBlocksBuilder, RunShape
from callosum.framework.plugins import PluginError, Registry
from callosum.framework.study.errors import MISSING, Errors, Loc, Problem, validation_problems
from callosum.framework.study.expand import Prov
from callosum.framework.study.names import label_problem
from callosum.framework.study.spec import COMPONENT_FIELDS, ComponentRef, RunSpec
from callosum.framework.effectors import n_controls
from callosum.framework.provenance import code_of
from callosum.framework.configs import RolloutConfig


class _Named(BaseModel):
    model_config = ConfigDict(extra="allow")
    name: str


def resolve_component(kind: Kind, table: dict[str, Any], reg: Registry) -> ComponentRef | list[Problem]:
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
        return validation_problems(exc, component.config, top=("name",))
    return ComponentRef(name=name, params=config.model_dump(mode="json"), code=code_of(component.factory))


def resolve_run(data: dict[str, Any], prov: Prov, site: Loc, reg: Registry, errors: Errors) -> RunSpec | None:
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
        ref = resolve_component(kind, data[field], reg)
        if isinstance(ref, list):
            errors.add_all([((field, *loc), msg, value) for loc, msg, value in ref], where)
            data[field] = ComponentRef(name=str(data[field].get("name")))
            failed = True
        else:
            data[field] = ref
    failed = _resolve_probes(data, reg, errors, where) or failed
    label = data.get("label")
    if isinstance(label, str) and (problem := label_problem(label)) is not None:
        errors.add_all([(("label",), problem, MISSING)], where)  # the same rule on every database
        failed = True
    if not failed:
        problems = _network_options(data, reg) + _one_eta(data) + _probe_fits(data, reg) + _trainer_fits(data, reg)
        errors.add_all(problems, where)
        failed = bool(problems)
    try:
        spec = RunSpec.model_validate(data)
    except ValidationError as exc:
        errors.add_all(validation_problems(exc, RunSpec), where)
        return None
    return None if failed else spec


def _one_eta(data: dict[str, Any]) -> list[Problem]:
    """One step length: a network run drives the body η degrees a step (eq. 2,
    ``rollout.eta``) and learns from a planner that stepped its own ``eta``; the two must
    agree, or the network is taught steps of one length and scored taking another."""
    planner, rollout = data.get("planner"), data.get("rollout")
    if data.get("architecture") is None or not isinstance(planner, ComponentRef) or "eta" not in planner.params:
        return []
    rollout = rollout if isinstance(rollout, dict) else {}
    driven = rollout.get("eta", RolloutConfig.model_fields["eta"].default)
    if not isinstance(driven, (int, float)) or driven == planner.params["eta"]:
        return []  # (a malformed value is the run model's to report)
    where = ("rollout", "eta") if "eta" in rollout else ("planner", "eta")
    return [
        (
            where,
            f"rollout.eta = {driven} differs from planner.eta = {planner.params['eta']}: the network "
            "would be scored taking steps of another length than its teacher's (set both to one value)",
            MISSING,
        )
    ]


def _network_options(data: dict[str, Any], reg: Registry) -> list[Problem]:
    """Options that depend on the components: recurrent architectures train through
    time (``training.sequence`` filled with defaults, so it is part of the key) and
    others cannot; ``evaluation.lesion`` names blocks the network has;
    ``evaluation.subset`` and the names in ``training.subset_weights`` are subsets the
    task defines."""
    arch, training, evaluation = (data.get(k) for k in ("architecture", "training", "evaluation"))
    evaluation = evaluation if isinstance(evaluation, dict) else {}
    found: list[Problem] = []
    if isinstance(arch, ComponentRef):
        builder = reg.get("architecture", arch.name).build(arch.params)
        recurrent = getattr(builder, "recurrent", False)
        if recurrent and isinstance(training, dict) and training.get("relabel") is not None:
            found.append(
                (
                    ("training", "relabel"),
                    f"architecture {arch.name!r} is recurrent: its own-rollout rounds are training.sequence.relabel",
                    MISSING,
                )
            )
        if data.get("trainer") is not None:
            pass  # trained by its trainer: no imitation config to fill in (RunSpec refuses one)
        elif recurrent and (training is None or isinstance(training, dict)):
            data["training"] = {"sequence": {}, **(training or {})}
        elif isinstance(training, dict) and training.get("sequence") is not None and not recurrent:
            found.append(
                (
                    ("training", "sequence"),
                    f"architecture {arch.name!r} is not recurrent: it trains on (input, output) pairs, not sequences",
                    MISSING,
                )
            )
        if isinstance(evaluation.get("lesion"), list):
            found += _unknown_blocks(builder, arch.name, evaluation["lesion"], data, reg)
    weights = training.get("subset_weights") if isinstance(training, dict) else None
    named: list[tuple[Loc, Any]] = (
        [(("evaluation", "subset"), evaluation["subset"])] if evaluation.get("subset") is not None else []
    )
    named += [(("training", "subset_weights", name), name) for name in weights or {}]
    if named and isinstance(data.get("task"), ComponentRef):
        task = data["task"]
        body = data.get("body")
        built_body = reg.get("body", body.name).build(body.params) if isinstance(body, ComponentRef) else None
        subsets = getattr(reg.get("task", task.name).build(task.params, built_body), "subsets", {})
        known = ", ".join(map(repr, subsets)) or "none"
        found += [
            (loc, f"task {task.name!r} has no subset of that name (subsets: {known})", name)
            for loc, name in named
            if name not in subsets
        ]
    return found


def _resolve_probes(data: dict[str, Any], reg: Registry, errors: Errors, where: Callable[[Loc], Loc]) -> bool:
    """Resolve the run's ``probes`` list in place; True if any entry is wrong."""
    entries = data.get("probes")
    if not isinstance(entries, list):
        return False  # absent, or not a list: the run model reports it
    refs, failed = [], False
    for i, entry in enumerate(entries):
        ref = resolve_component("probe", entry, reg) if isinstance(entry, dict) else entry
        if isinstance(ref, list):
            errors.add_all([(("probes", i, *loc), msg, value) for loc, msg, value in ref], where)
            failed = True
        else:
            refs.append(ref)
    nulls = data.get("probe_nulls") or ()
    if not failed and isinstance(nulls, list) and all(n in NULLS for n in nulls):  # else the run model reports it
        refs += [
            ComponentRef(name=ref.name, params={**ref.params, "null": null}, code=ref.code)
            for null in nulls
            for ref in refs
            if ref.params.get("null", "") is None  # a probe that can run a null and names none itself
        ]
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
        return [
            (("probes", i, "name"), f"probe {p.name!r} needs a trained network: this run has no 'architecture'", p.name)
            for i, p in enumerate(probes)
        ]
    if not (isinstance(body, ComponentRef) and isinstance(task, ComponentRef)):
        return []
    built_body = reg.get("body", body.name).build(body.params)
    built_task = reg.get("task", task.name).build(task.params, built_body)
    builder = reg.get("architecture", arch.name).build(arch.params)
    network = builder.build(built_task.n_inputs, n_controls(built_body), built_task, 1.0)
    shape = RunShape(built_task, network, built_body)
    found: list[Problem] = []
    for i, p in enumerate(probes):
        reason = reg.get("probe", p.name).build(p.params).unfit(shape)
        if reason:
            found.append((("probes", i, "name"), f"probe {p.name!r} does not fit this run: {reason}", p.name))
    return found


def _shape(data: dict[str, Any], reg: Registry) -> RunShape | None:
    """The run's task, untrained network and body, built; None without all three."""
    arch, body, task = (data.get(k) for k in ("architecture", "body", "task"))
    if not (isinstance(arch, ComponentRef) and isinstance(body, ComponentRef) and isinstance(task, ComponentRef)):
        return None
    built_body = reg.get("body", body.name).build(body.params)
    built_task = reg.get("task", task.name).build(task.params, built_body)
    builder = reg.get("architecture", arch.name).build(arch.params)
    return RunShape(built_task, builder.build(built_task.n_inputs, n_controls(built_body), built_task, 1.0), built_body)


def _trainer_fits(data: dict[str, Any], reg: Registry) -> list[Problem]:
    """A trainer that cannot train this run (its body, task or network): its own ``unfit``."""
    trainer = data.get("trainer")
    if not isinstance(trainer, ComponentRef) or (shape := _shape(data, reg)) is None:
        return []  # none, or no network to train: the run model reports that
    reason = reg.get("trainer", trainer.name).build(trainer.params).unfit(shape)
    return (
        [(("trainer", "name"), f"trainer {trainer.name!r} cannot train this run: {reason}", trainer.name)]
        if reason
        else []
    )


def _unknown_blocks(builder: Any, arch: str, names: list[Any], data: dict[str, Any], reg: Registry) -> list[Problem]:
    """Lesioned block names the run's network does not have: those its builder declares
    (``block_names``) or, for a builder that declares none, those of a network built to
    check. Without a body and task the run model reports those instead."""
    body, task = data.get("body"), data.get("task")
    if not (isinstance(body, ComponentRef) and isinstance(task, ComponentRef)):
        return []
    if isinstance(builder, NamedBlocksBuilder):
        blocks = tuple(builder.block_names())
    else:
        built_body = reg.get("body", body.name).build(body.params)
        built_task = reg.get("task", task.name).build(task.params, built_body)
        blocks = tuple(builder.build(built_task.n_inputs, n_controls(built_body), built_task, 1.0).blocks)
    return [
        (("evaluation", "lesion"), f"architecture {arch!r} has no block {name!r} (blocks: {', '.join(blocks)})", name)
        for name in names
        if name not in blocks
    ]

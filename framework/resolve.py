"""A run's components, built once from its spec: the body, task, planner and network
builder every stage of the run (teacher data, training, evaluation, probes) shares."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from callosum.framework.contracts import ArchitectureBuilder, Body, Planner, Task
    from callosum.framework.study import RunSpec


@dataclass(frozen=True)
class RunComponents:
    """The built components of one run; ``planner``/``architecture`` None when it names none."""

    body: Body
    task: Task
    planner: Planner | None
    architecture: ArchitectureBuilder | None


def resolve(spec: RunSpec) -> RunComponents:
    """Build the run's components from their registered plugins and params."""
    optional = lambda field: None if getattr(spec, field) is None else spec.component(field)
    return RunComponents(spec.component("body"), spec.component("task"), optional("planner"), optional("architecture"))

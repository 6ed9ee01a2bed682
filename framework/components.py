"""The one record every plugin hook returns: a named, configurable component."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Literal

from pydantic import BaseModel, ConfigDict, Field

Kind = Literal["body", "task", "planner", "architecture", "probe", "executor", "trainer"]
KINDS: tuple[Kind, ...] = ("body", "task", "planner", "architecture", "probe", "executor", "trainer")


class ComponentConfig(BaseModel):
    """Base for component config models: unknown keys are errors, values are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True)


NULLS = ("untrained", "shuffled")
"""The control networks a probe can run on in place of the trained one
(:mod:`callosum.framework.probes.nulls`)."""


class ProbeConfig(ComponentConfig):
    """Base for probe config models: every probe can run on a control network instead of
    the trained one (``null``), with the same protocol, so that a claim is decided
    against what the architecture shows without its training."""

    null: Literal["untrained", "shuffled"] | None = Field(
        None,
        description="run on a control network: 'untrained' (the run's initial weights) or 'shuffled' "
        "(the trained weights permuted within each block)",
    )


@dataclass(frozen=True)
class Component:
    """A named component: ``factory(config)`` builds it from a validated ``config`` model.

    A task is built for a body: its factory is ``factory(config, body)`` (how many inputs
    it has and which belong to which effector depend on the body's effectors)."""

    name: str
    factory: Callable[..., Any]
    config: type[ComponentConfig]
    summary: str

    def build(self, params: dict[str, Any] | ComponentConfig | None = None, *context: Any) -> Any:
        """Validate ``params`` against the config model and build the component; a task's
        ``context`` is the body it is for."""
        cfg = params if isinstance(params, ComponentConfig) else self.config(**(params or {}))
        return self.factory(cfg, *context)

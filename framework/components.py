"""The one record every plugin hook returns: a named, configurable component."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Literal

from pydantic import BaseModel, ConfigDict

Kind = Literal["body", "task", "planner", "architecture", "probe", "executor"]
KINDS: tuple[Kind, ...] = ("body", "task", "planner", "architecture", "probe", "executor")


class ComponentConfig(BaseModel):
    """Base for component config models: unknown keys are errors, values are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True)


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

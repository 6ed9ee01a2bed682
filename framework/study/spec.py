"""The values a study file resolves to: components by name with full params, a run's
evaluation settings, one fully resolved run (hashed into its key) and the study.

Nothing here validates against the plugins: that is :mod:`.checks`' job, so these models
can be rebuilt from a database row or a results table without the components installed.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from callosum.framework.components import Kind
from callosum.framework.configs import RolloutConfig, TrainingConfig
from callosum.framework.study.tune import TuneSpec

if TYPE_CHECKING:
    from callosum.framework.plugins import Registry

COMPONENT_FIELDS: dict[str, Kind] = {
    "body": "body",
    "task": "task",
    "planner": "planner",
    "architecture": "architecture",
    "trainer": "trainer",
}
"""Run fields that name a component, mapped to the component kind they look up."""


class ComponentRef(BaseModel):
    """A component by name with its *full* params (defaults filled), JSON-able, and the
    id of the code that implements it (:func:`callosum.framework.provenance.code_id`:
    distribution, version, source hash; empty when not known). The code id is part of
    a run's key but not of its config."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    params: dict[str, Any] = {}
    code: str = ""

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
    subset: str | None = Field(
        None, description="score only this kind of the task's problems (e.g. the dual task's 'visual' or 'touch' half)"
    )
    lesion: tuple[str, ...] | None = Field(
        None, description="connection blocks zeroed in the trained network before it is scored (e.g. the commissure)"
    )
    stream: Literal["test", "tune"] = Field(
        "test",
        description="problem stream: 'test' for reported results, 'tune' for choosing recipes "
        "(the two never share a problem; docs/decisions.md)",
    )
    budget_factor: Annotated[float, Field(gt=0)] = Field(
        2.0,
        description="network runs: each task's step budget is this × the planner's own steps on it "
        "plus budget_margin (DESIGN §7), at most rollout.max_steps",
    )
    budget_margin: Annotated[int, Field(strict=True, ge=0)] = Field(20, description="steps added to the budget")
    strict: bool = Field(
        True,
        description="network runs: also score a second rollout under the task's strict "
        "'reached' reading (metrics *_strict)",
    )
    chain: Annotated[int, Field(strict=True, ge=2)] | None = Field(
        None,
        description="network runs: drive chains of this many consecutive problems (the task's "
        "continuous sampler), the network state never reset, scored movement by movement",
    )


class RecipeRef(BaseModel):
    """Where a run's recipe came from: trial ``trial`` of the search ``tune`` (the name of
    a study with a ``[tune]`` table; ``callosum tune STUDY --best`` prints this line)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    tune: str = Field(min_length=1)
    trial: Annotated[int, Field(strict=True, ge=0)]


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
    trainer: ComponentRef | None = Field(
        None,
        description="train the network by this plugin's method (a 'trainer' component) instead of imitating "
        "the planner ('training'); the planner is then optional and only scores",
    )
    rollout: RolloutConfig | None = None
    evaluation: EvaluationConfig = EvaluationConfig()
    probes: tuple[ComponentRef, ...] = Field(
        (),
        description="probes run on the trained network; not part of "
        "the run's key (results are keyed by run and probe config)",
    )
    probe_nulls: tuple[Literal["untrained", "shuffled"], ...] = Field(
        (),
        description="each probe also runs on these control networks (its config's 'null'): "
        "'untrained' (the run's initial weights), 'shuffled' (trained weights permuted within each block)",
    )
    recipe: RecipeRef | None = Field(
        None,
        description="the tune trial this run's recipe came from (callosum tune STUDY --best); "
        "recorded in the run's provenance, not part of its key",
    )

    @model_validator(mode="after")
    def _network_run(self) -> "RunSpec":
        """A run with an architecture trains it on its planner's trajectories: it needs
        the planner, and gets full training and rollout configs (defaults filled in, so
        they are part of the key); without one, those tables make no sense. A run with a
        ``trainer`` trains by the trainer's method: no ``training`` table, and its planner
        (optional) is no teacher, only the yardstick of its evaluation's step budget."""
        if self.architecture is None:
            for field in ("training", "rollout", "trainer"):
                if getattr(self, field) is not None:
                    raise ValueError(f"'{field}' needs an 'architecture' to train and drive")
            if self.evaluation.lesion is not None:
                raise ValueError("'evaluation.lesion' needs an 'architecture': a planner has no blocks to lesion")
            return self
        if self.trainer is not None:
            if self.training is not None:
                raise ValueError(
                    "'training' configures imitation of the planner: a run with a 'trainer' takes its settings "
                    "in the trainer's table"
                )
            if self.rollout is None:
                object.__setattr__(self, "rollout", RolloutConfig())
            return self
        if self.planner is None:
            raise ValueError("a network run needs a 'planner' to generate its teacher data (or a 'trainer')")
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
            if field in ("label", "probes", "probe_nulls", "recipe") or value is None:
                continue
            if isinstance(value, ComponentRef):
                out[field] = value.table()
            elif isinstance(value, BaseModel):  # unset options (None) omitted, as above
                out[field] = value.model_dump(mode="json", exclude_none=True)
            else:
                out[field] = value
        return out

    @property
    def code(self) -> dict[str, str]:
        """The code id of each of the run's components that has one, by field."""
        refs = {field: getattr(self, field) for field in COMPONENT_FIELDS}
        return {field: ref.code for field, ref in refs.items() if ref is not None and ref.code}

    @property
    def key(self) -> str:
        """Hash of :meth:`resolved` and :attr:`code`: a run is its config run by its code,
        so editing a component's source makes its runs new. The label is excluded: it is
        a display name, and renaming a run must not make a finished run look new."""
        code = self.code
        text = json.dumps({"config": self.resolved(), "code": code} if code else self.resolved(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @classmethod
    def from_resolved(
        cls, config: dict[str, Any], label: str | None = None, code: dict[str, str] | None = None
    ) -> "RunSpec":
        """Rebuild a run from its stored :meth:`resolved` config (the inverse map) and,
        for the same key, its stored :attr:`code`."""
        data: dict[str, Any] = {"label": label}
        for field, value in config.items():
            if field in COMPONENT_FIELDS:
                params = {k: v for k, v in value.items() if k != "name"}
                data[field] = ComponentRef(name=value["name"], params=params, code=(code or {}).get(field, ""))
            else:
                data[field] = value
        return cls.model_validate(data)

    def component(self, field: str, registry: Registry | None = None) -> Any:
        """Build the component named by ``field`` (e.g. ``"planner"``) from its params.

        The one member that needs the plugins: it imports the registry when called, so a
        spec stays a plain value that loads and hashes without them."""
        from callosum.framework.plugins import registry as default_registry

        ref = getattr(self, field)
        if ref is None:
            raise ValueError(f"run {self.key} has no {field}")
        context = (self.component("body", registry),) if field == "task" else ()
        return (registry or default_registry()).get(COMPONENT_FIELDS[field], ref.name).build(ref.params, *context)


DEVICE_PATTERN = r"^(cpu|cuda(:[0-9]+)?)$"  # a torch device a study may train on


class Study(BaseModel):
    """A validated study: its executor and its expanded runs, in deterministic order."""

    model_config = ConfigDict(frozen=True)

    name: str
    description: str = ""
    path: Path
    executor: ComponentRef
    runs: list[RunSpec]
    reference: dict[str, dict[str, float]] = {}
    baselines: list[str] = []  # reference runs shown beside the study's (STUDY or STUDY:LABEL)
    device: str = "cpu"  # where networks train (not part of any key: float-close, not bit-identical, on a GPU)
    ensemble_seeds: int | None = None  # most seeds in one ensemble (None: a whole row); no part of any key
    tune: TuneSpec | None = None  # its [tune] table: the recipe search `callosum tune` runs

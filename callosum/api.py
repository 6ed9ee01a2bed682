"""The plugin API: everything a plugin author imports, from one module.

A plugin is a module of hook implementations, each returning :class:`Component` records
(a name, a factory, its :class:`ComponentConfig` model, a summary)::

    from callosum.api import Component, ComponentConfig, hookimpl

    @hookimpl
    def callosum_architectures():
        return [Component("my-net", MyBuilder, MyConfig, "What it is, in one line.")]

What is here, by what it is for (``docs/plugins.md`` is the tutorial; these names'
docstrings are the reference):

- **Hooks**: :data:`hookimpl` (the one decorator of hook implementations), and
  :mod:`hookspecs <callosum.framework.hookspecs>`, the hook specifications
  (``callosum_bodies``, ``callosum_tasks``, ``callosum_planners``,
  ``callosum_architectures``, ``callosum_probes``, ``callosum_executors``,
  ``callosum_trainers``).
- **Components**: :class:`Component`, :class:`ComponentConfig` (the base of every
  component's config model), :data:`Kind`, :data:`KINDS`.
- **Contracts** (runtime-checkable protocols of what each kind's object provides):
  :class:`Body` (its limbs: :class:`Effector`; optional :class:`DynamicBody`, whose
  ``step`` replaces the default :func:`kinematic_step`; :class:`StatefulBody`, whose state
  is more than its posture (``initial_state(q)``, ``step_state(state, out)``,
  ``posture(state)``, ``n_controls`` outputs); :class:`TouchBody`; :class:`BoxBody`,
  the members that follow from the others, to inherit); what the
  framework reads of effectors: :func:`effector_names`, :func:`effector_tips`,
  :func:`effector_joints`, :func:`joint_mask`, :func:`per_effector_max`, and of what a
  network drives: :func:`is_stateful`, :func:`n_controls`; :class:`Task` (:class:`HoldingTask`,
  :class:`SubsetTask`, :class:`StateTask`: input from a stateful body's whole state), :class:`Planner`, :class:`ArchitectureBuilder`
  (:class:`NamedBlocksBuilder`), :class:`Probe`, :class:`Executor`, :class:`Trainer` (a
  training method a study selects, ``trainer = {...}``; its metrics :data:`TrainingMetric`); :data:`CONTRACTS`
  (kind → protocol), :func:`members`, :func:`missing`.
- **Networks**: :class:`Network`, the one network class every architecture's network
  subclasses (its docstring is the network contract); ``Hidden``, the layers its
  ``step`` reports; the optional capabilities (:data:`CAPABILITIES`:
  :class:`RecurrentNetwork` ``run``, :class:`LogisticRecurrentNetwork` ``matrices()``
  giving :class:`Matrices`, :class:`AuxiliaryNetwork`), :func:`capabilities`,
  :func:`has_capability` and :func:`missing_capability` (the one-line reason a probe's
  ``unfit`` gives for a network without one).
- **Data**: :class:`Problems` (per-problem arrays; ``PROBLEM_FIELDS``,
  :func:`problem_arrays`, :func:`as_problems`), ``Array``, the codes of
  ``Body.classify`` (``SAFE``, ``NEAR``, ``COLLIDING``, ``OUT_OF_BOUNDS``),
  :class:`Trajectories` (what a planner returns), :class:`Scores` and ``OUTCOMES`` (what
  scoring makes of trajectories).
- **Probes**: :class:`ProbeConfig` (the base of a probe's config: its ``null`` runs the
  same protocol on a control network, one of ``NULLS``), :class:`ProbeContext` (what
  ``run`` receives), :class:`ProbeResult` (what it returns: :class:`Rows` and
  artifacts), :class:`RunShape` (what ``unfit`` sees),
  :class:`Record` and :class:`Units` (recorded activity and its unit labels); the run
  configs a context carries: :class:`RunSpec`, :class:`EvaluationConfig`,
  :class:`RolloutConfig`.
- **Checking**: :func:`check_component` (exercises a component against its contract;
  ``callosum_checker`` is the same as a pytest fixture) and :class:`ContractError`.

``import callosum.api`` does not import torch: the names that need it (:class:`Network`,
the probe contract, :func:`check_component`) are loaded when first used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from callosum.framework import hookimpl, hookspecs
from callosum.framework.components import KINDS, NULLS, Component, ComponentConfig, Kind, ProbeConfig
from callosum.framework.capabilities import (
    CAPABILITIES,
    AuxiliaryNetwork,
    Capability,
    LogisticRecurrentNetwork,
    Matrices,
    RecurrentNetwork,
    capabilities,
    has_capability,
    missing_capability,
)
from callosum.framework.configs import RolloutConfig
from callosum.framework.contracts import (
    COLLIDING,
    CONTRACTS,
    NEAR,
    OUT_OF_BOUNDS,
    PROBLEM_FIELDS,
    SAFE,
    ArchitectureBuilder,
    Array,
    Body,
    DynamicBody,
    Effector,
    Executor,
    HoldingTask,
    NamedBlocksBuilder,
    Planner,
    Probe,
    Problems,
    RunShape,
    StatefulBody,
    StateTask,
    SubsetTask,
    Task,
    TouchBody,
    as_problems,
    field_shape,
    members,
    missing,
    problem_arrays,
)
from callosum.framework.trainers import Trainer, TrainingMetric
from callosum.framework.bodies import CONTACT_EPS, BoxBody
from callosum.framework.effectors import (
    ALL,
    effector_joints,
    effector_names,
    effector_tips,
    is_stateful,
    joint_mask,
    kinematic_step,
    n_controls,
    per_effector_max,
)
from callosum.framework.drive.scoring import OUTCOMES, Scores
from callosum.framework.drive.trajectories import Trajectories

if TYPE_CHECKING:
    from callosum.framework.network import Hidden, Network
    from callosum.framework.probes import ProbeContext, ProbeResult, Rows
    from callosum.framework.probes.record import Record, Units
    from callosum.framework.study import EvaluationConfig, RunSpec
    from callosum.framework.testing import ContractError, check_component

_LAZY = {
    "Network": "callosum.framework.network",
    "Hidden": "callosum.framework.network",
    "ProbeContext": "callosum.framework.probes",
    "ProbeResult": "callosum.framework.probes",
    "Rows": "callosum.framework.probes",
    "Record": "callosum.framework.probes.record",
    "Units": "callosum.framework.probes.record",
    "RunSpec": "callosum.framework.study",
    "EvaluationConfig": "callosum.framework.study",
    "check_component": "callosum.framework.testing",
    "ContractError": "callosum.framework.testing",
}
"""Names loaded on first use (they import torch, or the registry), by their module."""

__all__ = [
    # hooks
    "hookimpl",
    "hookspecs",
    # components
    "Component",
    "ComponentConfig",
    "ProbeConfig",
    "NULLS",
    "Kind",
    "KINDS",
    # contracts
    "Body",
    "TouchBody",
    "DynamicBody",
    "StatefulBody",
    "Effector",
    "BoxBody",
    "CONTACT_EPS",
    "kinematic_step",
    "ALL",
    "effector_names",
    "effector_tips",
    "effector_joints",
    "joint_mask",
    "per_effector_max",
    "is_stateful",
    "n_controls",
    "Task",
    "HoldingTask",
    "SubsetTask",
    "StateTask",
    "Planner",
    "ArchitectureBuilder",
    "NamedBlocksBuilder",
    "Probe",
    "Executor",
    "Trainer",
    "TrainingMetric",
    "CONTRACTS",
    "members",
    "missing",
    # networks
    "Network",
    "Hidden",
    "RecurrentNetwork",
    "LogisticRecurrentNetwork",
    "Matrices",
    "AuxiliaryNetwork",
    "Capability",
    "CAPABILITIES",
    "capabilities",
    "has_capability",
    "missing_capability",
    # data
    "Array",
    "Problems",
    "PROBLEM_FIELDS",
    "field_shape",
    "problem_arrays",
    "as_problems",
    "SAFE",
    "NEAR",
    "COLLIDING",
    "OUT_OF_BOUNDS",
    "Trajectories",
    "Scores",
    "OUTCOMES",
    # probes
    "ProbeContext",
    "ProbeResult",
    "Rows",
    "RunShape",
    "Record",
    "Units",
    "RunSpec",
    "EvaluationConfig",
    "RolloutConfig",
    # checking
    "check_component",
    "ContractError",
]


DATA_DOCS = {
    "hookimpl": "The decorator of hook implementations: ``@hookimpl def callosum_tasks(): ...``.",
    "Kind": 'A kind of component: ``"body"``, ``"task"``, ``"planner"``, ``"architecture"``, '
    '``"probe"``, ``"executor"`` or ``"trainer"``.',
    "KINDS": "Every :data:`Kind`, in that order.",
    "NULLS": 'The control networks a probe can run on (:class:`ProbeConfig` ``null``): ``"untrained"``, '
    '``"shuffled"``.',
    "CONTRACTS": "The protocol a component factory's result satisfies, per kind.",
    "TrainingMetric": "One metric a :class:`Trainer` returns: ``(name, step, value)``.",
    "Hidden": "What :meth:`Network.step` reports: ``{layer: activity (B, units)}``.",
    "CAPABILITIES": "The optional parts of the network contract by name (``run``, ``matrices``, "
    "``auxiliary``): a :class:`Capability` each.",
    "Array": "Any numpy array (shapes are in the docstrings).",
    "CONTACT_EPS": "A clearance at or below this is contact (``BoxBody.classify``; round-off in touching cases).",
    "ALL": 'The side of a unit or input that belongs to no one effector: ``"all"``.',
    "PROBLEM_FIELDS": "Per-problem shape of each declared :class:`Problems` field (after the leading n).",
    "SAFE": "Code 0 of :meth:`Body.classify`: clear of contact.",
    "NEAR": "Code 1 of :meth:`Body.classify`: closer than ``thickness``.",
    "COLLIDING": "Code 2 of :meth:`Body.classify`: segments intersect.",
    "OUT_OF_BOUNDS": "Code 3 of :meth:`Body.classify`: a joint outside the limits.",
    "OUTCOMES": "The outcomes of :class:`Scores`: reached, colliding, stopped, out of bounds, oscillating.",
}
"""The docstrings of the names that are values, not classes, functions or modules (what
the reference in ``docs/plugins.md`` shows for them)."""


def __getattr__(name: str) -> Any:
    """The names of :data:`_LAZY`, imported when first asked for."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'callosum.api' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

"""Typed contracts: every member the framework and the built-in plugins use on each kind
of component, as runtime-checkable :class:`typing.Protocol` classes.

A plugin's factory returns an object satisfying the protocol of its kind (see
:data:`CONTRACTS`); nothing needs to inherit from these classes, except that a network
must subclass :class:`callosum.framework.network.Network`, the one network class:
its docstring is the network contract, and the optional parts a network may add (a
whole-sequence ``run``, the ``matrices()`` of a logistic recurrence, auxiliary targets)
are the capability protocols of :data:`callosum.framework.capabilities.CAPABILITIES`, which
:func:`~callosum.framework.capabilities.missing_capability` names when a probe or the
training needs one the network lacks. ``isinstance(obj, Body)``
checks that the members exist; :func:`callosum.framework.testing.check_component` also calls
them on small inputs and says what is wrong. Postures are joint angles in degrees, arrays
of shape (..., n_joints). Plugin authors import all of this from :mod:`callosum.api`.

The contract layer's bottom but for :mod:`.trainers` (the trainer protocol): it names
the network class and a planner's trajectories (type-only), and nothing above them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, Required, TypedDict, cast, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from callosum.framework.trainers import Trainer

if TYPE_CHECKING:
    from callosum.framework.components import Kind
    from callosum.framework.drive.trajectories import Trajectories
    from callosum.framework.network import Network


Array = NDArray[Any]
"""Any numpy array (shapes are in the docstrings)."""


class Problems(TypedDict, total=False):
    """A batch of n problems: per-problem arrays, each of length n.

    ``start`` is always there; the others as the task needs. A task with more kinds of
    problem data declares them in a subclass (``class MyProblems(Problems, total=False)``);
    the framework passes arrays it does not know through unchanged.
    """

    start: Required[Array]  # (n, n_joints) start postures
    goal: Array  # (n, n_joints) goal postures (posture-to-posture)
    target_pos: Array  # (n,) arc position of a touch target on the body; NaN = none
    targets: Array  # (n, n_effectors, 2) one workspace point per effector's tip; NaN where absent
    target_mask: Array  # (n, n_effectors) bool: which effector has a target
    hold: Array  # (n,) int: steps to hold still at the goal (continuous movement)


def problem_arrays(problems: Problems) -> dict[str, Array]:
    """``problems`` itself, typed as a plain ``{name: array}`` dict: a TypedDict's values
    read as ``object``, though every value of a :class:`Problems` is an array."""
    return cast("dict[str, Array]", problems)


def as_problems(arrays: Mapping[str, Array] | Problems) -> Problems:
    """``arrays`` itself, typed as :class:`Problems` (per-problem arrays, ``start`` among them)."""
    return cast(Problems, arrays)


PROBLEM_FIELDS: dict[str, tuple[int | str, ...]] = {
    "start": ("n_joints",),
    "goal": ("n_joints",),
    "target_pos": (),
    "targets": ("n_effectors", 2),
    "target_mask": ("n_effectors",),
    "hold": (),
}
"""Per-problem shape of each declared :class:`Problems` field (after the leading n; names read from the body)."""


def field_shape(field: str, body: Body) -> tuple[int, ...]:
    """The per-problem shape of a declared :class:`Problems` field for this body."""
    sizes = {"n_joints": body.n_joints, "n_effectors": len(body.effectors)}
    return tuple(sizes[d] if isinstance(d, str) else d for d in PROBLEM_FIELDS[field])


@dataclass(frozen=True)
class Effector:
    """One limb of a body, as the body declares it.

    ``name`` is what the framework calls the limb's side (segregated networks' layers,
    probe rows, input units: a unit's side is an effector name or ``"all"``); ``joints``
    index the posture's joints the limb moves; ``tip`` indexes the points of
    :meth:`Body.forward` that is its hand (what visual targets and ``hand_ik`` place);
    ``limits`` are the (lo, hi) degrees of each of its joints, inside the body's
    ``joint_limits`` box (the box the configuration-space grids cover).
    """

    name: str
    joints: tuple[int, ...]
    tip: int
    limits: tuple[float, float]


SAFE, NEAR, COLLIDING, OUT_OF_BOUNDS = 0, 1, 2, 3
"""The codes of :meth:`Body.classify`."""


@runtime_checkable
class Body(Protocol):
    """A body: its effectors, kinematics, collision geometry and configuration-space grids.

    Every method takes batches of postures. Codes of :meth:`classify`: 0 safe, 1 near
    (closer than ``thickness``), 2 colliding, 3 out of bounds. ``effectors`` declares its
    limbs (:class:`Effector`: any number, each with its joints, tip and limits); nothing
    in the framework assumes how many there are. How a network's output moves the body
    is its :meth:`DynamicBody.step` if it has one, else the kinematic default
    (:func:`callosum.framework.effectors.kinematic_step`, eq. 2); a body whose state is
    more than its posture is a :class:`StatefulBody`.
    """

    config: Any  # the validated config model (tasks read e.g. ``config.sensor_radius``)
    n_joints: int
    length: float  # segment length: the unit of workspace distances
    thickness: float  # the near-colliding distance
    joint_limits: tuple[float, float]  # (lo, hi) degrees, the same for every joint
    segments: Sequence[tuple[int, int]]  # index pairs into the points of forward(), for drawing
    effectors: Sequence[Effector]  # the limbs, in the order of targets' and masks' effector axis

    def params_hash(self) -> str:
        """Content hash of everything that shapes the geometry (cache keys use it)."""
        ...

    def forward(self, q: Array) -> Array:
        """Chain points (..., P, 2) of postures (..., n_joints)."""
        ...

    def hand_ik(self, tips: Array) -> tuple[Array, Array]:
        """Postures (n, n_joints) putting each effector's tip at ``tips`` (n, n_effectors, 2),
        and per-effector validity (n, n_effectors): in reach and inside the joint limits. A
        redundant limb (a family of postures per tip) picks one by a rule it documents."""
        ...

    def in_bounds(self, q: Array) -> Array:
        """Bool (...,): every joint inside the limits."""
        ...

    def clearance(self, q: Array) -> Array:
        """Smallest distance (...,) between checked segment pairs; 0 when intersecting."""
        ...

    def classify(self, q: Array) -> Array:
        """Codes (...,) uint8: safe / near / colliding / out of bounds."""
        ...

    def polyline_check(self, traj: Array, lengths: Array) -> tuple[Array, Array, Array]:
        """Certified continuous check of NaN-padded paths (n, T, n_joints) with ``lengths``
        (n,): smallest clearance (n,), index of the first posture ending a step in contact
        (-1 = none; 0 = the start), thick-arm contact anywhere (n,) bool."""
        ...

    def segment_clear(self, qa: Array, qb: Array) -> Array:
        """Bool (n,): the straight joint-space segment qa → qb is free of contact."""
        ...

    def cell_centres(self, resolution: int) -> Array:
        """Centres (resolution,) of the grid cells along one joint."""
        ...

    def grid_labels(self, resolution: int) -> Array:
        """Codes of every cell of a resolution^n_joints grid, by its centre posture."""
        ...

    def touch_bits(self, labels: Array) -> Array:
        """Per cell of a labelled grid, flattened row-major, the bit mask of the touch
        sensors its centre posture touches (self-touch planning): (cells, words) uint64,
        bit k % 64 of word k // 64 for sensor k, words = ceil(sensors / 64)."""
        ...


@runtime_checkable
class DynamicBody(Body, Protocol):
    """Optional: a body that owns its step dynamics (else the kinematic default)."""

    def step(self, q: Array, out: Array, eta: float) -> Array:
        """Postures (n, n_joints) after one network step from q (n, n_joints), given the
        network's outputs ``out`` (n, n_joints) in degrees and the step bound ``eta``."""
        ...


@runtime_checkable
class StatefulBody(Body, Protocol):
    """Optional: a body whose state is more than its posture (a muscle arm's joint angles
    and velocities, muscle activations and lengths). The network's ``n_controls`` outputs
    (motor commands, not degrees) drive the state, carried opaquely from
    :meth:`initial_state` through :meth:`step_state`; every posture-level consumer
    (scoring, goal tests, recordings, figures, posture fields) reads the joint angles
    :meth:`posture` exposes. It takes precedence over :meth:`DynamicBody.step`; the
    rollout's stop rule (``|out| < stop``) does not apply to it. A task may read the
    whole state (:class:`StateTask`), else it encodes the exposed posture."""

    n_controls: int  # the network's outputs: motor commands per step

    def initial_state(self, q: Array) -> Any:
        """The state of n bodies at rest at postures q (n, n_joints)."""
        ...

    def step_state(self, state: Any, out: Array) -> Any:
        """The state one network step later, given the network's outputs ``out`` (n, n_controls)."""
        ...

    def posture(self, state: Any) -> Array:
        """The joint angles (n, n_joints), degrees, that a state exposes."""
        ...


@runtime_checkable
class TouchBody(Body, Protocol):
    """Optional: a body with a touch-sensitive surface, walked by arc position
    s ∈ [0, ``arc_length``] (what self-touch tasks ask of a body)."""

    arc_length: float  # length of the touch surface, in arc-position units

    def touching_tip(self, q: Array, s: Array, radius: float) -> Array:
        """Per posture q (..., n_joints) and arc position s (...,): the index into the
        points of :meth:`forward` of the hand tip inside the touch half-disc of
        ``radius`` at s on that posture's own surface, or -1 (int, shape (...,))."""
        ...

    def surface_frame(self, points: Array, s: Array) -> tuple[Array, Array]:
        """Surface point (..., 2) and outward unit normal (..., 2) at arc positions s
        (...,) on chain points (..., P, 2) of :meth:`forward`."""
        ...


@runtime_checkable
class Task(Protocol):
    """An environment: problem samplers, the network's input code and the goal test.

    A task is built for a body (its factory is ``factory(config, body)``): ``n_inputs`` and
    ``input_sides`` follow the body's effectors. Every method that needs the body takes
    it first: ``(body, q, problems, …)``."""

    config: Any  # the validated config model (part of cache keys)
    n_inputs: int
    input_sides: Mapping[str, Sequence[int]]  # effector name → its input units (segregated networks split by it)
    problem_keys: tuple[str, ...]  # the arrays of a problems file

    def sample(self, body: Body, n: int, rng: np.random.Generator) -> Problems:
        """``n`` problems; the draws depend on ``rng`` alone."""
        ...

    def load_problems(self, arrays: Mapping[str, Array]) -> Problems:
        """Validated problems from a problems file's arrays (ValueError says what is wrong)."""
        ...

    def goal_postures(self, body: Body, problems: Problems) -> Array:
        """Goal postures (n, n_joints); NaN rows where the goal is not a posture."""
        ...

    def reached(self, body: Body, q: Array, problems: Problems, strict: bool = False) -> Array:
        """Bool (n, ...) per posture q (n, ..., n_joints): is problem i's goal reached?"""
        ...

    def withheld(self, problems: Problems) -> Problems:
        """The same problems with the target not shown yet (what a settling network sees)."""
        ...

    def encode(self, body: Body, q: Array, problems: Problems) -> Array:
        """Network input (n, ..., n_inputs) for postures q (n, ..., n_joints)."""
        ...


@runtime_checkable
class StateTask(Task, Protocol):
    """Optional: a task whose network input reads a :class:`StatefulBody`'s whole state
    (a muscle arm's proprioception: muscle lengths and velocities), not its posture alone."""

    def encode_state(self, body: Body, state: Any, problems: Problems) -> Array:
        """Network input (n, n_inputs) for the body states ``state`` (a batch of n)."""
        ...


@runtime_checkable
class HoldingTask(Task, Protocol):
    """Optional: a task whose strict reading also needs an idle arm held at every step."""

    def holding(self, body: Body, q: Array, problems: Problems) -> Array:
        """Bool (n, ...): every arm without a target still where it started."""
        ...


@runtime_checkable
class SubsetTask(Task, Protocol):
    """Optional: a task whose problems come in kinds that can be scored alone."""

    subsets: Mapping[str, Callable[[Problems], Array]]  # name → problems → bool mask (n,)


@runtime_checkable
class Planner(Protocol):
    """A teacher: turns problems into joint-space trajectories."""

    config: Any  # the validated config model (part of cache keys)

    def plan(
        self, body: Body, task: Task, problems: Problems, progress: Callable[[int], None] | None = None
    ) -> Trajectories:
        """One trajectory per problem, starting at its start posture; ``progress(k)`` is
        told as k more problems are done."""
        ...


@runtime_checkable
class ArchitectureBuilder(Protocol):
    """What an architecture factory returns. ``recurrent = True`` (optional, default
    False) makes runs train it through time; its networks then have capability ``run``
    (:class:`~callosum.framework.capabilities.RecurrentNetwork`)."""

    def build(self, n_inputs: int, n_outputs: int, task: Task, output_scale: float) -> Network:
        """A fresh, untrained network (a :class:`callosum.framework.network.Network`
        subclass); ``task.input_sides`` splits inputs by effector."""
        ...


@runtime_checkable
class NamedBlocksBuilder(ArchitectureBuilder, Protocol):
    """Optional: a builder that names its networks' blocks without building one, so that
    validating a study's ``evaluation.lesion`` costs no network (a builder without it
    has one built to check)."""

    def block_names(self) -> Sequence[str]:
        """The blocks of every network :meth:`build` gives, in the network's order."""
        ...


@dataclass(frozen=True)
class RunShape:
    """What a study check knows of a run before training: its task, its network
    (built, untrained) and its body, enough to tell whether a probe fits."""

    task: Task
    network: Any
    body: Any = None  # the run's Body (None: unknown, e.g. a test's hand-made shape)

    @property
    def recurrent(self) -> bool:
        return bool(getattr(self.network, "recurrent", False))


@runtime_checkable
class Probe(Protocol):
    """A measurement on a trained network."""

    def unfit(self, shape: RunShape) -> str | None:
        """Why the probe cannot run on a run of this shape, or None (checked at validation)."""
        ...

    def run(self, context: Any) -> Any:
        """Tidy rows and artifacts (a :class:`callosum.framework.probes.ProbeResult`) from
        trials collected through ``context`` (a :class:`callosum.framework.probes.ProbeContext`;
        both belong to the probe layer, above the contracts, so they are not named here)."""
        ...


@runtime_checkable
class Executor(Protocol):
    """Where a study's runs execute."""

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        """``(item, fn(item) or the exception it raised)`` per item, in completion order;
        ``items`` is lazy: take one only when a worker can start it."""
        ...


CONTRACTS: dict[Kind, type] = {
    "body": Body,
    "task": Task,
    "planner": Planner,
    "architecture": ArchitectureBuilder,
    "probe": Probe,
    "executor": Executor,
    "trainer": Trainer,
}
"""The protocol a component factory's result satisfies, per kind."""


def members(protocol: type) -> list[str]:
    """The attribute and method names a protocol (and its protocol bases) declares."""
    names: dict[str, None] = {}
    for cls in reversed(protocol.__mro__):
        if cls is object or cls is Protocol or cls.__module__ == "typing":
            continue
        for name in [*getattr(cls, "__annotations__", {}), *vars(cls)]:
            if not name.startswith("_"):
                names[name] = None
    return list(names)


def missing(obj: object, protocol: type) -> list[str]:
    """The members of ``protocol`` that ``obj`` lacks (empty: ``isinstance`` holds)."""
    return [name for name in members(protocol) if not hasattr(obj, name)]

"""The optional parts of the network contract (:data:`CAPABILITIES`), as runtime-checkable
:class:`typing.Protocol` classes: a whole-sequence ``run``, the ``matrices()`` of a
logistic recurrence, auxiliary targets. What every network has is the base class
:class:`callosum.framework.network.Network`; :func:`missing_capability` names what a
network lacks when a probe or the training needs one of these. Plugin authors import
all of this from :mod:`callosum.api`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, TypedDict, runtime_checkable

from callosum.framework.contracts import members

if TYPE_CHECKING:
    import torch

    from callosum.framework.contracts import Array, Body


@runtime_checkable
class RecurrentNetwork(Protocol):
    """Capability ``run``: a network trained through time (its builder and the network
    set ``recurrent = True``) also runs a whole sequence at once."""

    def run(self, x: torch.Tensor, h: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Inputs (T, B, n_inputs) from state ``h`` → outputs (T, B, n_outputs) and hidden
        activity (T, B, units)."""
        ...


class Matrices(TypedDict):
    """What :meth:`LogisticRecurrentNetwork.matrices` gives: the whole network as one
    logistic recurrence over its H hidden units (every hidden layer of ``step``, in that
    order) h ← σ(b_hidden + w_in·x + (w_rec + w_comm)·h), out = w_out·h + b_out."""

    w_in: torch.Tensor  # (H, n_inputs)
    w_rec: torch.Tensor  # (H, H)
    w_comm: torch.Tensor | None  # (H, H): blocks kept apart from w_rec (a detached commissure), or None
    w_out: torch.Tensor  # (n_outputs, H)
    b_hidden: torch.Tensor  # (H,)
    b_out: torch.Tensor  # (n_outputs,)


MATRIX_KEYS = ("w_in", "w_rec", "w_comm", "b_hidden", "w_out", "b_out")
"""The keys of :class:`Matrices`."""


@runtime_checkable
class LogisticRecurrentNetwork(Protocol):
    """Capability ``matrices``: a recurrent network whose step is one logistic recurrence
    gives it as matrices (what the ``fixed-points`` probe solves). The activity ``step``
    reports, its layers concatenated in order, is the recurrence's h: from activity h
    and input x the next step's activity is σ(b_hidden + w_in·x + (w_rec + w_comm)·h) and
    its output w_out·h' + b_out (``check_component`` checks this on two steps)."""

    def matrices(self) -> Matrices:
        """The recurrence as matrices (a :class:`Matrices`; lesions show through)."""
        ...


@runtime_checkable
class AuxiliaryNetwork(Protocol):
    """Capability ``auxiliary``, for a network trained on pairs: an auxiliary target
    beside the movement (e.g. the ``modular`` net's danger readout trained on the body's
    clearance). The training adds ``auxiliary_loss`` on each minibatch to the movement
    loss; a network whose ``auxiliary_targets`` gives None is trained exactly as one
    without these (:mod:`callosum.framework.learn.auxiliary`)."""

    def auxiliary_targets(self, body: Body, postures: Array) -> Array | None:
        """One target row per training posture (n, k), computed once before training, or
        None for no auxiliary loss."""
        ...

    def auxiliary_loss(self, x: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """The weighted auxiliary loss (a scalar) of inputs ``x`` against their target rows."""
        ...


@dataclass(frozen=True)
class Capability:
    """An optional part of the network contract: the protocol declaring its members,
    what it gives, and what in callosum needs it."""

    protocol: type
    gives: str
    needed_by: str


CAPABILITIES: dict[str, Capability] = {
    "run": Capability(
        RecurrentNetwork,
        "run(x, h): inputs (T, B, n_inputs) from state h → outputs (T, B, n_outputs) and activity (T, B, units)",
        "training through time (a builder with recurrent = True)",
    ),
    "matrices": Capability(
        LogisticRecurrentNetwork,
        "matrices() with w_in, w_rec, w_comm, b_hidden, w_out, b_out: the step as one logistic recurrence "
        "h ← σ(b_hidden + w_in·x + (w_rec + w_comm)·h), out = w_out·h + b_out",
        "the fixed-points probe",
    ),
    "auxiliary": Capability(
        AuxiliaryNetwork,
        "auxiliary_targets(body, postures) → rows (n, k) or None, and auxiliary_loss(x, targets) → a scalar",
        "an auxiliary loss beside the movement in pair training",
    ),
}
"""The optional parts of the network contract, by name. What every network has (named
blocks, sizes, ``step``'s layers, lesions …) is the base class
:class:`callosum.framework.network.Network`, not a capability."""


def _spelled(protocol: type, name: str) -> str:
    return f"{name}()" if callable(getattr(protocol, name, None)) else name


def _lacks(network: object, protocol: type) -> list[str]:
    """The members of ``protocol`` that ``network`` lacks, methods spelled ``name()``
    (a method must be callable)."""
    out = []
    for name in members(protocol):
        method = callable(getattr(protocol, name, None))
        value = getattr(network, name, None)
        if value is None or (method and not callable(value)):
            out.append(_spelled(protocol, name))
    return out


def has_capability(network: object, name: str) -> bool:
    """Whether ``network`` has every member of capability ``name`` (:data:`CAPABILITIES`)."""
    return not _lacks(network, CAPABILITIES[name].protocol)


def capabilities(network: object) -> list[str]:
    """The names of the capabilities (:data:`CAPABILITIES`) ``network`` has."""
    return [name for name in CAPABILITIES if has_capability(network, name)]


def missing_capability(network: object, name: str) -> str | None:
    """None when ``network`` has capability ``name``; else one line naming the member it
    lacks, what that member gives and what needs it (what a probe's ``unfit`` returns)."""
    cap = CAPABILITIES[name]
    lacking = _lacks(network, cap.protocol)
    if not lacking:
        return None
    return (
        f"{type(network).__name__} has no {' or '.join(lacking)} ({cap.needed_by} needs {cap.gives}; "
        f"callosum.api.{cap.protocol.__name__})"
    )

"""Which runs train in a seed ensemble (issue 31): a run's training config and its built
network decide, so that the trained-network cache (:mod:`.trained`), the runner's rows
(:mod:`.ensemble_runs`) and the worker agree on it."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from callosum.framework.configs import TrainingConfig
    from callosum.framework.learn.networks import Network
    from callosum.framework.study import RunSpec


def spec_reason(spec: RunSpec) -> str | None:
    """Why run ``spec``'s training config keeps it out of an ensemble (None: it does not):
    it must be a network run, without ``training.select`` or, trained through time,
    ``training.sequence.relabel``."""
    cfg = spec.training
    if cfg is None:
        return f"{spec.label}: not a network run"
    if cfg.sequence is not None and cfg.sequence.relabel is not None:
        return f"{spec.label}: training.sequence.relabel"
    if cfg.select is not None:
        return f"{spec.label}: training.select"
    return None


def network_reason(model: Network, cfg: TrainingConfig) -> str | None:
    """Why this built network cannot train in an ensemble under ``cfg`` (None: it can):
    trained through time, the recurrence kernel must fit it
    (:func:`.ensemble_sequences.sequences_ensemble_reason`); on pairs, the layered
    kernel (the feedforward net: a grouping-invariant grouped bmm); and it asks for no
    auxiliary loss."""
    from callosum.framework.learn.ensemble_kernels import LayeredKernel
    from callosum.framework.learn.ensemble_sequences import sequences_ensemble_reason

    if cfg.sequence is not None:
        return sequences_ensemble_reason(cfg, [model])
    if getattr(model, "auxiliary_targets", None) is not None:
        return f"{type(model).__name__} asks for an auxiliary loss"
    if not LayeredKernel.fits([model]):
        return f"{type(model).__name__} is not a layered logistic net"
    return None


def ensemble_trains(spec: RunSpec, model: Network) -> bool:
    """Whether run ``spec`` (its network as built) trains in an ensemble, alone or with its row."""
    return spec_reason(spec) is None and spec.training is not None and network_reason(model, spec.training) is None

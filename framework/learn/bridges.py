"""Bridges out of the framework: a trained run's network as a plain ``torch.nn.Module``.

>>> from callosum.framework import load_network
>>> net = load_network("2e10", db="sqlite:///results.db")     # doctest: +SKIP
>>> out, state, hidden = net.step(x, net.initial_state(len(x)))  # doctest: +SKIP
>>> net.run_key, list(net.blocks)                             # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import Engine

from callosum.framework.store.db import DEFAULT_URL


def load_network(run: str, db: str | Engine = DEFAULT_URL, study: str | None = None) -> Any:
    """The trained network of finished run ``run`` (a key or unique prefix; ``study``
    for a key in several studies), ready to use: a :class:`callosum.framework.network.Network`
    (a ``torch.nn.Module``) with the run's trained weights (checked against their
    sha256), in eval mode, its named connection blocks in ``net.blocks``, driven one step
    at a time by ``net.step(x, state)`` (``x``: the task's input code, (batch,
    n_inputs) float32), output in degrees by ``net.degrees(out)``. Also carries
    ``run_key`` (not ``run``: a recurrent network's ``run`` is its sequence method),
    ``label``, ``config`` (the resolved config), ``body`` and ``task`` (built
    components, e.g. ``net.task.encode(net.body, q, problems)`` makes its input).
    Raises KeyError (no such run, or it trained no network), FileNotFoundError or
    ValueError (a missing or changed weights file)."""
    from callosum.framework.drive.scored import scored_network
    from callosum.framework.store import results as R

    spec = R.run_spec(run, db=db, study=study)
    key, label, config = spec.key, spec.label, spec.resolved()
    if spec.architecture is None:
        assert spec.planner is not None  # a run without a network is a planner's run
        raise KeyError(f"run {key} trained no network (it evaluated planner {spec.planner.name!r})")
    weights = R.artifact(key, "weights", db=db, study=study)
    net = scored_network(spec, weights=weights)  # the network as the run scored it
    model, body, task = net.model, net.body, net.task
    model.eval()
    # plain attributes on the network, which nn.Module's __setattr__ types as Tensor | Module
    model.run_key, model.label, model.config, model.body, model.task = key, label, config, body, task  # type: ignore[assignment]
    return model

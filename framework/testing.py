"""Contract checks for plugin authors, in the spirit of pytest's ``pytester``.

:func:`check_component` builds a component from its default config (or ``params``) and
calls every member of its contract (:mod:`callosum.framework.contracts`) on small inputs; the
first thing missing or wrong raises :class:`ContractError` (an ``AssertionError``) that
names the component, the member and what was expected. In a test::

    def test_my_body(callosum_checker):
        callosum_checker("body", "my-body")

The ``callosum_checker`` fixture is registered with pytest through callosum's ``pytest11``
entry point, so any project with callosum installed has it. pytest itself is optional:
without it this module imports and :func:`check_component` works; only the fixture is
missing. Plugin authors import both names from :mod:`callosum.api`.

What is exercised per kind: a body's geometry on random postures and a 4-per-joint grid;
a task on 6 problems of the chosen body; a planner on 3 problems of the chosen task; an
architecture by stepping, running, lesioning and reloading an untrained network (and
comparing its ``block_names()``, if it has them, with the network's blocks), and every
optional capability (:data:`~callosum.framework.capabilities.CAPABILITIES`) the network
has, or has some members of: ``run`` against ``step``, ``matrices()`` against two
steps, the auxiliary targets and loss on a few postures; a
probe's ``unfit`` on every built-in task × architecture (``run`` needs a trained network:
exercise it with ``callosum probe``); an executor by mapping ``math.sqrt`` over a lazy
iterator with one failing item; a trainer's ``unfit`` on the chosen body, task and
architecture, and two trainings from one seed (metrics, weights changed, alike). The checks are in :mod:`.testing_body` (bodies),
:mod:`.testing_components` (tasks, planners, executors) and :mod:`.testing_networks` (architectures, probes), on
what :mod:`.testing_base` shares.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from callosum.framework.components import Component, Kind
from callosum.framework.contracts import CONTRACTS, missing
from callosum.framework.plugins import registry
from callosum.framework.testing_base import Checker, ContractError
from callosum.framework.testing_body import check_body, check_params_hash
from callosum.framework.testing_components import check_executor, check_planner, check_task
from callosum.framework.testing_networks import check_architecture, check_probe, check_trainer

__all__ = ["KIND_CHECKS", "ContractError", "check_component"]


def check_component(
    kind: Kind,
    component: str | Component,
    params: Mapping[str, Any] | None = None,
    *,
    body: str = "two-arm-planar",
    task: str = "posture-to-posture",
    architecture: str = "recurrent",
) -> Any:
    """Build ``component`` (a registered name or a :class:`Component`) and exercise its
    contract; tasks, planners, architectures and trainers run on the registered ``body``
    and planners, architectures and trainers on ``task``; a trainer trains a network of
    ``architecture`` (give it small ``params``: the check trains twice). Returns the built object."""
    comp = registry().get(kind, component) if isinstance(component, str) else component
    check = Checker(kind, comp.name)
    context = (registry().get("body", body).build(),) if kind == "task" else ()  # a task is built for a body
    built = check.call("building it from its config", comp.build, dict(params or {}), *context)
    contract = CONTRACTS[kind]
    lacking = missing(built, contract)
    check.expect(not lacking, f"lacks {', '.join(lacking)} (callosum.api.{contract.__name__})")
    if kind == "body":
        check_params_hash(check, comp, built, dict(params or {}))  # needs the component: it rebuilds it
    if kind == "trainer":
        check_trainer(check, built, body, task, architecture)
    else:
        KIND_CHECKS[kind](check, built, body, task)
    return built


KIND_CHECKS: dict[Kind, Callable[[Checker, Any, str, str], None]] = {
    "body": check_body,
    "task": check_task,
    "planner": check_planner,
    "architecture": check_architecture,
    "probe": check_probe,
    "executor": check_executor,
    "trainer": check_trainer,
}


try:
    import pytest
except ImportError:  # a plain install: check_component works, only the fixture needs pytest
    pass
else:

    @pytest.fixture
    def callosum_checker() -> Callable[..., Any]:
        """:func:`check_component`, as a fixture for plugin authors' tests."""
        return check_component

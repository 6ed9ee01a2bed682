"""The plugin API: one module (``callosum.api``) holds every name a plugin imports, one
``Network`` class with declared capabilities, one hookimpl spelling, and a checker that
needs no pytest."""

from __future__ import annotations

import inspect
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
from pydantic import Field

import callosum
import callosum.api as api
from callosum.api import (
    Component,
    ComponentConfig,
    ContractError,
    Hidden,
    Network,
    RunShape,
    capabilities,
    check_component,
    missing_capability,
)
from callosum.framework import contracts
from callosum.framework.plugins import registry
from helpers import two_arm

ROOT = Path(__file__).resolve().parents[1]


def _python(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)


@pytest.mark.parametrize("name", api.__all__)
def test_every_name_is_importable_and_documented(name):
    value = getattr(api, name)
    documented = inspect.isclass(value) or inspect.isroutine(value) or inspect.ismodule(value)
    assert inspect.getdoc(value) if documented else api.DATA_DOCS.get(name), f"callosum.api.{name} has no docs"


def test_star_import_gives_exactly_the_api():
    namespace: dict[str, Any] = {}
    exec("from callosum.api import *", namespace)
    assert set(namespace) - {"__builtins__"} == set(api.__all__)


def test_import_is_light_and_lazy_names_load_on_use():
    done = _python(
        "import sys, callosum.api as a\n"
        "assert 'torch' not in sys.modules, 'import callosum.api imported torch'\n"
        "from callosum.api import Network, ProbeContext, check_component\n"
        "assert 'torch' in sys.modules\n"
    )
    assert done.returncode == 0, done.stderr


def test_one_hookimpl_marker_under_every_name():
    assert api.hookimpl is callosum.hookimpl is callosum.framework.hookimpl


def test_built_in_plugins_example_and_docs_use_the_one_spelling():
    old = re.compile(r"from callosum(\.framework)? import hookimpl|from callosum\.framework\.components import")
    files = [*ROOT.glob("plugins/**/*.py"), *ROOT.glob("examples/**/*.py"), ROOT / "docs" / "plugins.md"]
    offenders = [str(p.relative_to(ROOT)) for p in files if old.search(p.read_text())]
    assert offenders == []
    hooks = [p for p in files if "@hookimpl" in p.read_text()]
    assert len(hooks) > 20 and all("from callosum.api import" in p.read_text() for p in hooks)


def test_one_network_class():
    assert api.Network is Network
    assert not hasattr(contracts, "Network")  # no second Network (the protocol is gone)
    assert "contract" in (Network.__doc__ or "") and "matrices()" in (Network.__doc__ or "")


def test_checker_imports_and_works_without_pytest():
    done = _python(
        "import sys\n"
        "sys.modules['pytest'] = None  # `import pytest` now fails\n"
        "import callosum.framework.testing as t\n"
        "assert not hasattr(t, 'callosum_checker')\n"
        "from callosum.api import check_component\n"
        "check_component('executor', 'local')\n"
        "print('checked')\n"
    )
    assert done.returncode == 0 and "checked" in done.stdout, done.stderr


def test_fixture_is_there_with_pytest(callosum_checker):
    assert callosum_checker is check_component


# -- network capabilities ------------------------------------------------------------


class GRUConfig(ComponentConfig):
    hidden: int = Field(6, ge=1)


class GRUNet(Network):
    """A recurrent network that is not a logistic recurrence: no matrices()."""

    recurrent = True

    def __init__(self, n_inputs: int, n_outputs: int, hidden: int, output_scale: float) -> None:
        super().__init__({"input": n_inputs, "hidden": hidden, "out": n_outputs}, [("hidden", "out")], output_scale)
        self.cell = torch.nn.GRUCell(n_inputs, hidden)

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(batch, self.sizes["hidden"])

    def step(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, Hidden]:
        h = self.cell(x, state)
        return self.into("out", {"hidden": h}), h, {"hidden": h}

    def run(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        outs, hs = [], []
        for t in range(x.shape[0]):
            out, h, _ = self.step(x[t], h)
            outs.append(out)
            hs.append(h)
        return torch.stack(outs), torch.stack(hs)


class GRUBuilder:
    recurrent = True

    def __init__(self, config: GRUConfig) -> None:
        self.config = config

    def build(self, n_inputs: int, n_outputs: int, task: Any, output_scale: float) -> Network:
        return GRUNet(n_inputs, n_outputs, self.config.hidden, output_scale)


def _arch(builder: type, net: type | None = None) -> Component:
    factory = builder if net is None else (lambda cfg: _Wrap(cfg, net))
    return Component("gru-test", factory, GRUConfig, "A test architecture.")


class _Wrap(GRUBuilder):
    def __init__(self, config: GRUConfig, net: type) -> None:
        super().__init__(config)
        self.net = net

    def build(self, n_inputs: int, n_outputs: int, task: Any, output_scale: float) -> Network:
        return self.net(n_inputs, n_outputs, self.config.hidden, output_scale)


@pytest.fixture(scope="module")
def task() -> Any:
    return registry().get("task", "posture-to-posture").build(None, two_arm())


def test_a_recurrent_gru_passes_the_checker_and_fixed_points_names_matrices(task):
    builder = check_component("architecture", _arch(GRUBuilder))
    net = builder.build(task.n_inputs, 4, task, 1.0)
    assert capabilities(net) == ["run"]
    reason = registry().get("probe", "fixed-points").build({}).unfit(RunShape(task, net))
    assert reason is not None and reason.startswith("GRUNet has no matrices()")
    assert "fixed-points probe" in reason and "w_rec" in reason
    assert reason == missing_capability(net, "matrices")
    assert "recurrent network" not in reason  # it is one: the old message said it was not


def test_builtin_capabilities(task):
    def built(name: str, **params: Any) -> Any:
        return registry().get("architecture", name).build(params).build(task.n_inputs, 4, task, 1.0)

    assert capabilities(built("recurrent")) == ["run", "matrices"]
    assert capabilities(built("partially-segregated", detach_commissure=True)) == ["run", "matrices"]
    assert capabilities(built("feedforward")) == []
    assert capabilities(built("modular")) == ["auxiliary"]
    assert missing_capability(built("recurrent"), "matrices") is None


class HalfAuxiliary(GRUNet):
    """Has auxiliary targets but no auxiliary loss."""

    def auxiliary_targets(self, body: Any, postures: Any) -> None:
        return None


class WrongMatrices(GRUNet):
    """Claims to be a logistic recurrence that its step is not."""

    def matrices(self) -> contracts.Matrices:
        h, n_in = self.sizes["hidden"], self.cell.input_size
        z = lambda *shape: torch.zeros(*shape)  # noqa: E731
        return {
            "w_in": z(h, n_in),
            "w_rec": z(h, h),
            "w_comm": None,
            "b_hidden": z(h),
            "w_out": self.block("hidden", "out").weight,
            "b_out": self.biases["out"],
        }


class MisshapenMatrices(WrongMatrices):
    def matrices(self) -> contracts.Matrices:
        m = super().matrices()
        m["w_rec"] = torch.zeros(2, 2)
        return m


@pytest.mark.parametrize(
    "net, message",
    [
        (
            HalfAuxiliary,
            r"has auxiliary_targets of capability 'auxiliary', but HalfAuxiliary has no auxiliary_loss\(\)",
        ),
        (WrongMatrices, r"matrices\(\) disagree with step"),
        (MisshapenMatrices, r"matrices\(\)\['w_rec'\] must be \(6, 6\) \(units: step's layers\), got \(2, 2\)"),
    ],
)
def test_the_checker_flags_a_broken_or_partial_capability(net, message):
    with pytest.raises(ContractError, match=message):
        check_component("architecture", _arch(GRUBuilder, net))


def test_a_recurrent_builder_without_run_names_it():
    class NoRun(GRUNet):
        run = None  # type: ignore[assignment]

    with pytest.raises(ContractError, match=r"must provide run\(x, h\): NoRun has no run\(\)"):
        check_component("architecture", _arch(GRUBuilder, NoRun))

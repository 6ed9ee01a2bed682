"""Architectures ``layered`` (subsumption) and ``modular`` (modules and a gate), §4.8.

The dissertation's nets never formed functional modules; its Discussion asks for nets
built from them (§4.8). Both architectures here can stand on a **frozen base**: the
trained network of another run, named by that run's config tables (``base``: body,
task, planner, architecture, training, rollout, seed; by default a small feedforward
net trained on the straight-line planner). The base is not trained here: when training
starts (the network's first ``train()``), its weights come from the trained-network
cache through the ordinary :func:`callosum.framework.drive.scored.scored_network` —
the same cache entry the base's own run in a study uses (trained then, if it is not
there yet) — and are frozen (``requires_grad`` False, and outside every block, so no
optimiser sees them). The net is then trained by the ordinary services on its own
planner's teacher set.

``layered`` (subsumption, "tenured" base): the base proposes a movement ``b(x)``; a
second network on top — layers ``t1``, ``t2`` (logistic), fed by the input and by the
base's proposal (``input->t1``, ``base->t1``, ``input->t2``, ``base->t2``, ``t1->t2``) —
adds a correction through ``t1->out`` and ``t2->out``: ``out = b(x) + correction``. The
output layer's bias is held at zero, so ``evaluation.lesion = ["t1->out", "t2->out"]``
removes the top layer exactly and leaves the base driving the body alone.

``modular`` (modules and a gate): a goal-seeking module (the frozen base, or with
``frozen_goal = false`` a module trained jointly: ``input->goal``, ``goal->goal_out``,
``input->goal_out``), a collision-avoidance module (``input->avoid``,
``avoid->avoid_out``; no output bias, so cutting ``avoid->avoid_out`` silences it) and a
gating module (``input->gate_h``, ``gate_h->gate``: one logistic unit ``g`` that weighs the
two by context): ``out = (1 − g)·goal + g·avoid``. The modules are trained jointly on the
planner's teacher set. The gate's activity is reported as hidden layer ``gate``, so
probes (``gate-clearance``) can read it along trajectories.

With ``clearance_weight > 0`` the avoidance module is also trained on the body's
clearance: a logistic readout ``danger`` (``avoid->danger``) learns the danger signal
d = exp(−clearance / ``clearance_scale``) (1 in contact, 1/e at ``clearance_scale``
segment lengths, → 0 far apart) of every training posture, an auxiliary loss
``clearance_weight · mean((danger − d)²)`` beside the movement loss
(:mod:`callosum.framework.learn.auxiliary`); with ``danger_to_gate`` the gate unit reads
the readout too (``danger->gate``: the explicit danger signal, which the gate may use or
not — nothing trains the gate on danger). The new blocks come after the others, so
every shared parameter starts as in the net without them; ``clearance_weight = 0``
builds exactly the net without them, trained exactly as before.

Both are feedforward (trained on (input, output) pairs); the base must be too.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from pydantic import Field, model_validator

from callosum.api import Component, ComponentConfig, Hidden, Kind, Network, hookimpl

COMPONENTS: dict[str, Kind] = {"body": "body", "task": "task", "planner": "planner", "architecture": "architecture"}


class BaseRun(ComponentConfig):
    """The run whose trained network is the frozen base: its config tables as a study's
    ``[[runs]]`` entry would give them after ``[defaults]`` are merged (so that a run of
    the same tables in a study is the same cache entry)."""

    body: dict[str, Any] = Field(default_factory=lambda: {"name": "two-arm-planar"})
    task: dict[str, Any] = Field(default_factory=lambda: {"name": "posture-to-posture"})
    planner: dict[str, Any] = Field(default_factory=lambda: {"name": "straight-line"})
    architecture: dict[str, Any] = Field(default_factory=lambda: {"name": "feedforward", "hidden": [4, 4]})
    training: dict[str, Any] = Field(default_factory=lambda: {"trajectories": 5000, "epochs": 10})
    rollout: dict[str, Any] = Field(default_factory=dict)
    seed: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _resolves(self) -> "BaseRun":
        base_spec(self)  # unknown components or fields are errors now, not after training
        return self


def base_spec(base: BaseRun) -> Any:
    """The base's :class:`~callosum.framework.study.RunSpec`, resolved as a study resolves a run."""
    from callosum.framework.plugins import registry
    from callosum.framework.provenance import code_of
    from callosum.framework.study import ComponentRef, RunSpec

    reg = registry()
    data: dict[str, Any] = {"seed": base.seed, "label": "base"}
    for field, kind in COMPONENTS.items():
        table = dict(getattr(base, field))
        if "name" not in table:
            raise ValueError(f"base.{field} needs a 'name'")
        name = table.pop("name")
        component = reg.get(kind, name)
        params = component.config(**table).model_dump(mode="json")
        data[field] = ComponentRef(name=name, params=params, code=code_of(component.factory))
    if getattr(
        reg.get("architecture", data["architecture"].name).build(data["architecture"].params), "recurrent", False
    ):
        raise ValueError("the base must be a feedforward architecture (trained on pairs)")
    data["training"], data["rollout"] = dict(base.training), dict(base.rollout)
    return RunSpec.model_validate(data)


def _freeze(module: torch.nn.Module) -> None:
    for p in module.parameters():
        p.requires_grad_(False)


class FrozenBaseNet(Network):
    """A network holding a frozen base network (``self.base``), loaded from the
    trained-network cache when training starts (see the module docstring)."""

    def __init__(
        self,
        sizes: dict[str, int],
        blocks: list[tuple[str, str]],
        output_scale: float,
        base: Network | None,
        base_run: BaseRun | None,
    ) -> None:
        super().__init__(sizes, blocks, output_scale)
        self.base = base
        self.base_run = base_run
        self.base_ready = base is None
        if base is not None:
            _freeze(base)

    def train(self, mode: bool = True) -> "FrozenBaseNet":
        super().train(mode)
        if mode and not self.base_ready:
            self.load_base()
        if self.base is not None:
            self.base.eval()
        return self

    def load_state_dict(self, *args: Any, **kwargs: Any) -> Any:
        out = super().load_state_dict(*args, **kwargs)
        self.base_ready = True  # a saved state holds the base's weights too
        return out

    def load_base(self) -> None:
        """The base run's trained weights, from the cache (trained there if missing): the
        base run's network as it was scored (it names no evaluation, so nothing is cut)."""
        from callosum.framework.drive.scored import scored_network

        assert self.base is not None and self.base_run is not None
        spec = base_spec(self.base_run)
        body, task = spec.component("body"), spec.component("task")
        if task.n_inputs != self.sizes["input"]:
            raise ValueError(f"the base's task has {task.n_inputs} inputs, this run's {self.sizes['input']}")
        trained = scored_network(spec, body, task).model
        with torch.no_grad():
            self.base.load_state_dict(trained.state_dict())
        _freeze(self.base)
        self.base_ready = True

    def proposal(self, x: torch.Tensor) -> tuple[torch.Tensor, Hidden]:
        """The base's output in this network's output units, and its hidden layers."""
        assert self.base is not None
        out, _, hidden = self.base.step(x, None)
        return self.base.degrees(out) / self.output_scale, {f"base_{k}": v for k, v in hidden.items()}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.step(x, None)[0]


def _base_network(base: BaseRun, n_inputs: int, n_outputs: int, task: Any, output_scale: float) -> Network:
    """The base's architecture, untrained (its weights are loaded when training starts)."""
    from callosum.framework.plugins import registry

    arch = dict(base.architecture)
    name = arch.pop("name")
    return registry().get("architecture", name).build(arch).build(n_inputs, n_outputs, task, output_scale)


# ----------------------------------------------------------------------- layered


class LayeredConfig(ComponentConfig):
    base: BaseRun = Field(default_factory=BaseRun, description="the run whose trained network is the frozen base")
    hidden: tuple[int, int] = Field((12, 12), description="units in the top network's layers t1 and t2")


class LayeredNet(FrozenBaseNet):
    def __init__(
        self,
        n_inputs: int,
        n_outputs: int,
        hidden: tuple[int, int],
        output_scale: float,
        base: Network,
        base_run: BaseRun,
    ) -> None:
        sizes = {"input": n_inputs, "base": n_outputs, "t1": hidden[0], "t2": hidden[1], "out": n_outputs}
        blocks = [
            ("input", "t1"),
            ("base", "t1"),
            ("input", "t2"),
            ("base", "t2"),
            ("t1", "t2"),
            ("t1", "out"),
            ("t2", "out"),
        ]
        super().__init__(sizes, blocks, output_scale, base, base_run)
        self.biases["out"].requires_grad_(False)  # zero: a cut top layer adds nothing at all

    def step(self, x: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any, Hidden]:
        b, base_hidden = self.proposal(x)
        t1 = torch.sigmoid(self.into("t1", {"input": x, "base": b}))
        t2 = torch.sigmoid(self.into("t2", {"input": x, "base": b, "t1": t1}))
        out = b + self.into("out", {"t1": t1, "t2": t2})
        return out, None, {**base_hidden, "t1": t1, "t2": t2}


class LayeredBuilder:
    def __init__(self, config: LayeredConfig) -> None:
        self.config = config

    def build(self, n_inputs: int, n_outputs: int, task: Any, output_scale: float) -> LayeredNet:
        base = _base_network(self.config.base, n_inputs, n_outputs, task, output_scale)
        return LayeredNet(n_inputs, n_outputs, self.config.hidden, output_scale, base, self.config.base)


# ----------------------------------------------------------------------- modular


class ModularConfig(ComponentConfig):
    frozen_goal: bool = Field(
        True,
        description="the goal-seeking module is the frozen base run's network "
        "(false: a module of goal_hidden units trained jointly with the others)",
    )
    goal: BaseRun = Field(default_factory=BaseRun, description="the base run (with frozen_goal)")
    goal_hidden: int = Field(8, ge=1, description="logistic units of the jointly trained goal module")
    avoid: int = Field(36, ge=1, description="logistic units of the collision-avoidance module")
    gate: int = Field(8, ge=1, description="logistic units of the gating module's hidden layer")
    clearance_weight: float = Field(
        0.0,
        ge=0,
        description="weight of the auxiliary loss training the avoidance module's danger readout "
        "(avoid->danger) on exp(-clearance/clearance_scale); 0: no readout, movements alone",
    )
    clearance_scale: float = Field(
        1 / 3, gt=0, description="clearance (segment lengths) at which the danger target has fallen to 1/e"
    )
    danger_to_gate: bool = Field(True, description="with a danger readout, the gate unit reads it (danger->gate)")


class ModularNet(FrozenBaseNet):
    def __init__(
        self, n_inputs: int, n_outputs: int, cfg: ModularConfig, output_scale: float, base: Network | None
    ) -> None:
        sizes = {"input": n_inputs, "avoid": cfg.avoid, "avoid_out": n_outputs, "gate_h": cfg.gate, "gate": 1}
        blocks = [("input", "avoid"), ("avoid", "avoid_out"), ("input", "gate_h"), ("gate_h", "gate")]
        if base is None:
            sizes |= {"goal": cfg.goal_hidden, "goal_out": n_outputs}
            blocks = [("input", "goal"), ("goal", "goal_out"), ("input", "goal_out"), *blocks]
        if cfg.clearance_weight > 0:  # appended: the other blocks' initial weights are unchanged
            sizes["danger"] = 1
            blocks += [("avoid", "danger")] + ([("danger", "gate")] if cfg.danger_to_gate else [])
        super().__init__(sizes, blocks, output_scale, base, cfg.goal if base is not None else None)
        self.biases["avoid_out"].requires_grad_(False)  # zero: a cut avoidance module adds nothing
        self.clearance_weight, self.clearance_scale = cfg.clearance_weight, cfg.clearance_scale

    def auxiliary_targets(self, body: Any, postures: np.ndarray) -> np.ndarray | None:
        """The danger target of each training posture (None without a danger readout)."""
        if not self.clearance_weight:
            return None
        return danger_signal(body.clearance(postures), self.clearance_scale)[:, None]

    def auxiliary_loss(self, x: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """``clearance_weight`` × the danger readout's mean squared error."""
        avoid = torch.sigmoid(self.into("avoid", {"input": x}))
        danger = torch.sigmoid(self.into("danger", {"avoid": avoid}))
        return self.clearance_weight * ((danger - targets) ** 2).mean()

    def step(self, x: torch.Tensor, state: Any = None) -> tuple[torch.Tensor, Any, Hidden]:
        hidden: Hidden = {}
        if self.base is not None:
            goal, hidden = self.proposal(x)
        else:
            hidden["goal"] = torch.sigmoid(self.into("goal", {"input": x}))
            goal = self.into("goal_out", {"input": x, "goal": hidden["goal"]})
        hidden["avoid"] = torch.sigmoid(self.into("avoid", {"input": x}))
        avoid = self.into("avoid_out", {"avoid": hidden["avoid"]})
        if "danger" in self.sizes:
            hidden["danger"] = torch.sigmoid(self.into("danger", {"avoid": hidden["avoid"]}))
        hidden["gate_h"] = torch.sigmoid(self.into("gate_h", {"input": x}))
        hidden["gate"] = g = torch.sigmoid(
            self.into("gate", {k: hidden[k] for k in ("gate_h", "danger") if k in hidden})
        )
        return (1.0 - g) * goal + g * avoid, None, hidden


def danger_signal(clearance: np.ndarray, scale: float) -> np.ndarray:
    """exp(−clearance / scale): 1 in contact, falling to 1/e at ``scale`` segment lengths."""
    return np.exp(-np.maximum(np.asarray(clearance, dtype=float), 0.0) / scale)


class ModularBuilder:
    def __init__(self, config: ModularConfig) -> None:
        self.config = config

    def build(self, n_inputs: int, n_outputs: int, task: Any, output_scale: float) -> ModularNet:
        cfg = self.config
        base = _base_network(cfg.goal, n_inputs, n_outputs, task, output_scale) if cfg.frozen_goal else None
        return ModularNet(n_inputs, n_outputs, cfg, output_scale, base)


@hookimpl
def callosum_architectures() -> list[Component]:
    return [
        Component(
            name="layered",
            factory=LayeredBuilder,
            config=LayeredConfig,
            summary="Subsumption: a frozen base run's network (straight-line reaching) plus a network on top "
            "that corrects its output; lesion t1->out, t2->out to remove the top (§4.8).",
        ),
        Component(
            name="modular",
            factory=ModularBuilder,
            config=ModularConfig,
            summary="Goal-seeking (frozen base or trained) and collision-avoidance modules weighed by a "
            "gating unit: out = (1-g) goal + g avoid (§4.8).",
        ),
    ]

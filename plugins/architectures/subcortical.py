"""Architecture ``segregated-subcortical`` (§4.6): the fully segregated net plus a second,
narrow route between the hemispheres.

Commissurotomy patients still coordinate their hands, so the dissertation conjectures a
second inter-hemispheric route besides the corpus callosum (§4.6). This wiring is the
fully segregated net of Fig. 16 — layers ``left`` and ``right``, each seeing only its own
side's inputs and driving only its own arm, joined by the commissure (``left->right``,
``right->left``) — plus a small shared "thalamic" layer of ``k`` logistic units fed by
both hemispheres and feeding both:

- ``left->thalamus``, ``right->thalamus``: into the thalamic layer (no input, no output);
- with ``delay`` = d > 0, a chain of d relay layers of k units
  (``thalamus->relay1``, …, ``relay{d-1}->relay{d}``), each one more step of delay;
- ``thalamus->left``, ``thalamus->right`` (or ``relay{d}->left``, ``relay{d}->right``):
  back into both hemispheres.

Every block acts on the previous step's activity, so the commissure crosses in one step
and the subcortical route in 2 + ``delay`` steps. The block names keep the two routes
apart for ``evaluation.lesion``: ``["left->right", "right->left"]`` cuts the commissure
alone; adding ``"left->thalamus", "right->thalamus"`` (names that hold for every delay)
cuts the subcortical route too. With ``commissure = false`` the net has no commissure at
all (callosal agenesis: trained with the route as the only crossing).
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

from callosum.api import Component, ComponentConfig, hookimpl
from callosum.plugins.architectures.recurrent import SIDES, RecurrentNet, _halves, two_sides

COMMISSURE = ("left->right", "right->left")
SUBCORTICAL_IN = ("left->thalamus", "right->thalamus")


class SubcorticalConfig(ComponentConfig):
    hidden: int = Field(16, ge=1, description="logistic units in each of the left and right layers")
    k: int = Field(4, ge=1, description="units of the shared thalamic layer (and of each relay layer)")
    delay: int = Field(
        0,
        ge=0,
        le=8,
        description="relay layers of k units after the thalamic one: each adds a "
        "step to the subcortical crossing (2 + delay steps; the commissure takes 1)",
    )
    detach_commissure: bool = Field(False, description="commissure passes activity forward but no error back")
    commissure: bool = Field(
        True, description="false: no commissure at all (callosal agenesis), the route is the only crossing"
    )


def relay_layers(delay: int) -> list[str]:
    """The subcortical route's layers in order: ``thalamus``, then ``relay1`` … ``relay{delay}``."""
    return ["thalamus", *(f"relay{i}" for i in range(1, delay + 1))]


class SubcorticalBuilder:
    recurrent = True

    def __init__(self, config: SubcorticalConfig) -> None:
        self.config = config

    def build(self, n_inputs: int, n_outputs: int, task: Any, output_scale: float) -> RecurrentNet:
        two_sides(task)
        cfg, sides = self.config, SIDES
        route = relay_layers(cfg.delay)
        hidden = dict.fromkeys(sides, cfg.hidden) | dict.fromkeys(route, cfg.k)
        inputs: dict[str, tuple[int, ...] | None] = {side: tuple(task.input_sides[side]) for side in sides}
        lateral = [(a, b) for a in sides for b in sides if cfg.commissure or a == b]
        lateral += [(side, route[0]) for side in sides]
        lateral += list(zip(route[:-1], route[1:]))
        lateral += [(route[-1], side) for side in sides]
        return RecurrentNet(
            n_inputs,
            n_outputs,
            hidden,
            inputs,
            lateral,
            _halves(n_outputs),
            COMMISSURE if cfg.commissure else (),
            cfg.detach_commissure and cfg.commissure,
            output_scale,
        )


@hookimpl
def callosum_architectures() -> list[Component]:
    return [
        Component(
            name="segregated-subcortical",
            factory=SubcorticalBuilder,
            config=SubcorticalConfig,
            summary="Fully segregated net plus a narrow shared thalamic layer of k units (optionally delayed), "
            "a second route between the hemispheres (§4.6).",
        )
    ]

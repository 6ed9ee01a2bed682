"""Built-in body plugin ``two-arm-planar`` (DESIGN §1)."""

from callosum.api import Component, hookimpl
from callosum.plugins.two_arm_planar.body import TwoArmPlanar, TwoArmPlanarConfig


@hookimpl
def callosum_bodies() -> list[Component]:
    return [
        Component(
            name="two-arm-planar",
            factory=TwoArmPlanar,
            config=TwoArmPlanarConfig,
            summary="Two 2-joint planar arms on an immobile body segment (DESIGN §1).",
        )
    ]

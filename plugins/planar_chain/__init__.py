"""Built-in body plugins ``one-arm-planar`` and ``three-link-planar``: one planar arm
beside an immobile trunk (geometry in :mod:`callosum.plugins.planar_chain.body`)."""

from callosum.api import Component, hookimpl
from callosum.plugins.planar_chain.body import OneArmPlanarConfig, PlanarChain, ThreeLinkPlanarConfig


@hookimpl
def callosum_bodies() -> list[Component]:
    return [
        Component(
            name=OneArmPlanarConfig.body_name,
            factory=PlanarChain,
            config=OneArmPlanarConfig,
            summary="One 2-link planar arm beside an immobile trunk segment.",
        ),
        Component(
            name=ThreeLinkPlanarConfig.body_name,
            factory=PlanarChain,
            config=ThreeLinkPlanarConfig,
            summary="One redundant 3-link planar arm beside an immobile trunk segment.",
        ),
    ]

"""callosum: neural-network models of bilateral motor coordination, built from plugins."""

from typing import Any

import pluggy

hookimpl = pluggy.HookimplMarker("callosum")
"""Decorator for plugin hook implementations: ``@hookimpl def callosum_bodies(): ...``.
Plugins import it from :mod:`callosum.api` (the one spelling); this is where it is made."""


def __getattr__(name: str) -> Any:
    """``callosum.framework.load_network`` without importing torch on ``import callosum.framework``."""
    if name == "load_network":  # the same as callosum.load_network: your database, then the reference bundle
        from callosum import load_network

        return load_network
    raise AttributeError(f"module 'callosum.framework' has no attribute {name!r}")

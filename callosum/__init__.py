"""callosum: neural-network models of bilateral motor coordination, built from plugins.

The installed names are ``callosum.framework`` (the core, from the repository's
``framework/`` folder) and ``callosum.plugins`` (the built-in plugins, from ``plugins/``);
a plugin author imports everything from one module, :mod:`callosum.api`::

    from callosum.api import Component, ComponentConfig, hookimpl

    @hookimpl
    def callosum_architectures(): ...

``callosum.hookimpl`` is the same marker, kept for plugins written before
:mod:`callosum.api`; ``callosum.load_network`` loads a finished run's network.
"""

from importlib.metadata import PackageNotFoundError, version
from typing import Any

from callosum.framework import hookimpl

try:
    __version__ = version("callosum")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["hookimpl", "load_network", "__version__"]


def __getattr__(name: str) -> Any:
    """``callosum.load_network`` without importing torch on ``import callosum``."""
    if name == "load_network":
        from callosum.framework.learn.bridges import load_network

        return load_network
    raise AttributeError(f"module 'callosum' has no attribute {name!r}")

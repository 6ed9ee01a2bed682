"""callosum: neural-network models of bilateral motor coordination, built from plugins.

The installed names are ``callosum.framework`` (the core, from the repository's
``framework/`` folder) and ``callosum.plugins`` (the built-in plugins, from ``plugins/``);
a plugin author imports everything from one module, :mod:`callosum.api`::

    from callosum.api import Component, ComponentConfig, hookimpl

    @hookimpl
    def callosum_architectures(): ...

``callosum.hookimpl`` is the same marker, kept for plugins written before
:mod:`callosum.api`; ``callosum.load_network`` loads a finished run's network.

A study's results as pandas DataFrames, one import away::

    import callosum

    callosum.runs("table1")            # one row per run: key, label, status, seed
    callosum.metrics("table1")         # every metric of every run (tidy)
    callosum.probe_results("probes")   # every probe row of the study's runs (tidy)

(each takes ``db=`` a SQLAlchemy URL, default ``sqlite:///results.db``).
"""

from importlib.metadata import PackageNotFoundError, version
from typing import Any

from callosum.framework import hookimpl

try:
    __version__ = version("callosum")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["hookimpl", "load_network", "metrics", "probe_results", "runs", "__version__"]

_READERS = {"metrics": "metrics", "runs": "runs", "probe_results": "probes"}  # name here: in store.results


def __getattr__(name: str) -> Any:
    """``callosum.load_network`` and the results readers without importing torch,
    SQLAlchemy or pandas on ``import callosum``."""
    if name == "load_network":
        from callosum.framework.learn.bridges import load_network

        return load_network
    if name in _READERS:
        from callosum.framework.store import results

        return getattr(results, _READERS[name])
    raise AttributeError(f"module 'callosum' has no attribute {name!r}")

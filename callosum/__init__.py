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

(each takes ``db=`` a SQLAlchemy URL, default ``sqlite:///results.db``). The reference
runs shipped with callosum (the bundle ``callosum publish`` writes) are one database
more: ``callosum.metrics("table1", db=callosum.reference_db())``; ``load_network`` looks
there for a run your database lacks.
"""

from importlib.metadata import PackageNotFoundError, version
from typing import Any

from callosum.framework import hookimpl

try:
    __version__ = version("callosum")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["hookimpl", "load_network", "metrics", "probe_results", "reference_db", "runs", "__version__"]

_READERS = {"metrics": "metrics", "runs": "runs", "probe_results": "probes"}  # name here: in store.results


def load_network(run: str, db: Any = None, study: str | None = None) -> Any:
    """The trained network of finished run ``run`` (a key or unique prefix) in ``db`` (a
    SQLAlchemy URL or engine, default ``sqlite:///results.db``) or, when ``db`` has no such
    run, in the reference bundle: a ``torch.nn.Module`` with the run's verified weights
    (:func:`callosum.framework.learn.bridges.load_network` says what it carries), and
    ``reference``, True for a reference run."""
    from callosum.framework.learn.bridges import load_network as load
    from callosum.framework.store.engines import DEFAULT_URL
    from callosum.framework.store.sources import run_source

    source = run_source(run, DEFAULT_URL if db is None else db, study)
    net = load(run, db=source.db, study=study)
    net.reference = source.reference
    return net


def reference_db() -> Any:
    """The reference bundle's database (a read-only SQLAlchemy engine, for any reader's
    ``db=``), checked against its manifest; None when no bundle is installed."""
    from callosum.framework.store.bundle import load_bundle

    bundle = load_bundle()
    return None if bundle is None else bundle.engine


def __getattr__(name: str) -> Any:
    """The results readers without importing SQLAlchemy or pandas on ``import callosum``."""
    if name in _READERS:
        from callosum.framework.store import results

        return getattr(results, _READERS[name])
    raise AttributeError(f"module 'callosum' has no attribute {name!r}")

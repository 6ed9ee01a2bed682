"""Executor ``dask``: a study's runs on dask.distributed workers — a LocalCluster on this
machine, or the scheduler at ``address`` for many machines (e.g. SLURM via dask-jobqueue).

Workers receive the job (the resolved run spec and its folders) and return its outcome;
the driver alone writes the database. A worker that dies (killed, out of memory, lost)
costs its run a retry, ``retries`` times, before the run is recorded failed with the
cause. Needs the optional extra ``callosum[dask]``.
"""

from __future__ import annotations

import itertools
import uuid
from collections.abc import Hashable
from typing import Any, Callable, Iterable, Iterator

from pydantic import Field

from callosum.framework import hookimpl
from callosum.framework.components import Component, ComponentConfig
from callosum.framework.plugins import PluginError


class DaskConfig(ComponentConfig):
    address: str | None = Field(None, description="scheduler to use, e.g. tcp://host:8786; unset: a LocalCluster")
    workers: int = Field(2, ge=1, description="LocalCluster: worker processes")
    threads_per_worker: int = Field(1, ge=1, description="LocalCluster: runs at a time per worker")
    memory_limit: str = Field("auto", description="LocalCluster: per worker, e.g. '4GiB' ('auto': an even share)")
    retries: int = Field(1, ge=0, description="resubmissions of a run whose worker died")


def run_in_worker(fn: Callable[[Any], Any], threads: int, item: Any) -> Any:
    """``fn(item)`` on a worker, with numba and torch held to the worker's thread share
    first (both default to one thread per core, which oversubscribes a shared node)."""
    import numba
    import torch

    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]  # set at import
    torch.set_num_threads(threads)
    return fn(item)


class DaskExecutor:
    """Yields ``(item, result)`` or ``(item, exception)`` as runs finish, keeping as many
    runs in flight as the cluster has worker threads (``items`` is consumed lazily)."""

    def __init__(self, config: DaskConfig) -> None:
        self.config = config

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        try:
            import dask
            from distributed import Client, LocalCluster, as_completed
        except ImportError:
            raise PluginError("executor 'dask' needs dask.distributed: pip install 'callosum[dask]'") from None
        cfg, cluster = self.config, None
        # A worker death is this executor's retry, not the scheduler's (its default is 3).
        with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
            if cfg.address is None:
                cluster = LocalCluster(
                    n_workers=cfg.workers,
                    threads_per_worker=cfg.threads_per_worker,
                    memory_limit=cfg.memory_limit,
                    processes=True,
                    dashboard_address=None,
                )
            client = Client(cluster if cluster is not None else cfg.address)
        try:
            slots = sum(client.nthreads().values()) or 1  # a scheduler may still be waiting for workers
            owners: dict[Hashable, tuple[Any, int]] = {}  # future key -> (item, worker deaths so far)
            futures = as_completed()

            def submit(item: Any, deaths: int) -> None:
                future = client.submit(
                    run_in_worker, fn, cfg.threads_per_worker, item, key=f"callosum-run-{uuid.uuid4().hex}", pure=False
                )
                owners[future.key] = (item, deaths)
                futures.add(future)

            pending = iter(items)
            for item in itertools.islice(pending, slots):
                submit(item, 0)
            for future in futures:
                item, deaths = owners.pop(future.key)
                if future.status != "finished" and deaths < cfg.retries:
                    submit(item, deaths + 1)  # its worker died: the run starts over elsewhere
                    continue
                yield item, future.result() if future.status == "finished" else future.exception()
                future.release()
                for nxt in itertools.islice(pending, 1):
                    submit(nxt, 0)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


@hookimpl
def callosum_executors() -> list[Component]:
    return [
        Component(
            name="dask",
            factory=DaskExecutor,
            config=DaskConfig,
            summary="Run a study's runs on dask.distributed: a LocalCluster, or a scheduler address.",
        )
    ]

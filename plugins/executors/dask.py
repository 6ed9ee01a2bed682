"""Executor ``dask``: a study's runs on dask.distributed workers — a LocalCluster on this
machine, or the scheduler at ``address`` for many machines (e.g. SLURM via dask-jobqueue).

Workers receive the job (the resolved run spec and its folders) and return its outcome;
the driver alone writes the database. A worker that dies (killed, out of memory, lost)
costs its run a retry, ``retries`` times, before the run is recorded failed with the
cause. Needs the optional extra ``callosum[dask]``.

A scheduler at ``address`` exchanges pickles with this driver: whoever runs that host can
run code here (and reads every job). So a scheduler is used only on a loopback address
(``127.0.0.0/8``, ``::1``, ``localhost``, ``inproc://``) unless the study says
``trusted = true`` or ``callosum run --trust-scheduler`` does; anything else is refused
before connecting. A scheduler that does not complete its handshake within ``timeout``
seconds (one that accepts the connection and never answers) is one line, exit 1.
"""

from __future__ import annotations

import asyncio
import ipaddress
import itertools
import uuid
from collections.abc import Hashable
from typing import Any, Callable, Iterable, Iterator

from pydantic import Field, model_validator
from pydantic_core import PydanticCustomError

from callosum.api import Component, ComponentConfig, hookimpl
from callosum.framework.plugins import PluginError


class DaskConfig(ComponentConfig):
    address: str | None = Field(None, description="scheduler to use, e.g. tcp://host:8786; unset: a LocalCluster")
    workers: int = Field(2, ge=1, description="LocalCluster: worker processes")
    threads_per_worker: int = Field(1, ge=1, description="LocalCluster: runs at a time per worker")
    memory_limit: str = Field("auto", description="LocalCluster: per worker, e.g. '4GiB' ('auto': an even share)")
    retries: int = Field(1, ge=0, description="resubmissions of a run whose worker died")
    timeout: float = Field(30.0, gt=0, description="seconds the scheduler at `address` has to answer a connection")
    trusted: bool = Field(
        False,
        description="use a scheduler `address` that is not loopback: the driver exchanges pickles with "
        "that host (it can run code here); `callosum run --trust-scheduler` says the same",
    )

    @model_validator(mode="after")
    def _trusted_host(self) -> "DaskConfig":
        """A scheduler address not on this machine only when trusted: its host would
        exchange pickles with this driver (checked when the study is read)."""
        if self.address is None or self.trusted or loopback(self.address):
            return self
        raise PydanticCustomError(
            "untrusted_scheduler",
            "address '{address}' is not a loopback address, and a scheduler exchanges pickles with this "
            "driver (its host can run code here): if you trust that host, set trusted = true in the "
            "study's [executor] or pass --trust-scheduler",
            {"address": self.address},
        )


class SchedulerUnreachable(PluginError):
    """The scheduler at ``address`` did not answer in time: it may later (exit status 1)."""

    exit_code = 1


def loopback(address: str) -> bool:
    """Does ``address`` (``tcp://host:port``, ``host:port``, ``inproc://…``) name this
    machine without leaving it? Literal loopback IPs and ``localhost`` only: a name that
    merely resolves to one is not trusted (what it resolves to can change)."""
    scheme, _, rest = address.rpartition("://")
    if scheme == "inproc":
        return True
    host = rest.split("/", 1)[0]
    if host.startswith("["):  # [::1]:8786
        host = host[1 : host.find("]")] if "]" in host else host[1:]
    elif host.count(":") == 1:
        host = host.partition(":")[0]
    host = host.lower().rstrip(".")
    if host == "localhost" or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _handshake(address: str, timeout: float) -> None:
    """Connect to the scheduler and complete distributed's handshake within ``timeout``
    (its own connect timeout does not cover the handshake: a peer that accepts and never
    answers hangs it); :class:`SchedulerUnreachable` otherwise."""
    from distributed.comm import connect
    from distributed.security import Security

    async def shake() -> None:
        args = Security().get_connection_args("client")
        comm = await asyncio.wait_for(connect(address, timeout=timeout, **args), timeout)
        await comm.close()

    try:
        asyncio.run(shake())
    except (asyncio.TimeoutError, OSError) as error:
        said = f": {str(error).strip().splitlines()[0]}" if str(error).strip() else ""
        raise SchedulerUnreachable(
            f"executor 'dask': the scheduler at {address} did not answer within {timeout:g} s "
            f"(the [executor] timeout sets the wait){said}"
        ) from None
    except Exception as error:  # it answered, but not as a dask scheduler does
        said = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise SchedulerUnreachable(
            f"executor 'dask': {address} did not answer as a dask scheduler does ({type(error).__name__}: {said})"
        ) from None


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
        if cfg.address is not None:
            _handshake(cfg.address, cfg.timeout)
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
            client = Client(cluster if cluster is not None else cfg.address, timeout=cfg.timeout)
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

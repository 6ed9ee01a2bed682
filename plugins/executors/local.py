"""Executor ``local``: runs in this process, or in a pool of worker processes."""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable, Iterable, Iterator

from pydantic import Field

from framework import hookimpl
from framework.components import Component, ComponentConfig


class LocalConfig(ComponentConfig):
    workers: int = Field(1, ge=1, description="1 = in-process; more = a pool of processes")


def share_cores(workers: int) -> None:
    """In a worker: use this worker's share of the cores for numba's threads, so
    ``workers`` processes do not each start a thread per core and oversubscribe them."""
    import numba

    threads = max(1, (os.cpu_count() or 1) // workers)
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))


class LocalExecutor:
    """Yields ``(item, result)`` or ``(item, exception)`` as each item finishes.

    Worker processes are *spawned*, not forked: numba's and torch's thread pools do not
    survive a fork. An exception inside one item never stops the others.
    """

    def __init__(self, config: LocalConfig) -> None:
        self.workers = config.workers

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        items = list(items)
        if self.workers == 1:
            for item in items:
                try:
                    yield item, fn(item)
                except Exception as exc:
                    yield item, exc
            return
        ctx = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=share_cores,
                                   initargs=(self.workers,))
        try:
            futures = {pool.submit(fn, item): item for item in items}
            for future in as_completed(futures):
                exc = future.exception()
                yield futures[future], exc if exc is not None else future.result()
        except BaseException:  # interrupted (or the consumer stopped): no orphaned workers
            for process in list(getattr(pool, "_processes", {}).values()):  # the stdlib has no public
                process.terminate()  # terminate before Python 3.14's terminate_workers()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown()


@hookimpl
def callosum_executors() -> list[Component]:
    return [
        Component(
            name="local",
            factory=LocalExecutor,
            config=LocalConfig,
            summary="Run a study's runs in-process or in a local process pool.",
        )
    ]

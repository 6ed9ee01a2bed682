"""Executor ``local``: runs in this process, or in a pool of worker processes."""

from __future__ import annotations

import itertools
import multiprocessing
import os
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Callable, Iterable, Iterator

from pydantic import Field

from callosum.api import Component, ComponentConfig, hookimpl


class LocalConfig(ComponentConfig):
    workers: int = Field(1, ge=1, description="1 = in-process; more = a pool of processes")


def share_cores(workers: int) -> None:
    """In a worker: use this worker's share of the cores for numba's threads, so
    ``workers`` processes do not each start a thread per core and oversubscribe them."""
    import numba

    threads = max(1, (os.cpu_count() or 1) // workers)
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]  # set at import


class LocalExecutor:
    """Yields ``(item, result)`` or ``(item, exception)`` as each item finishes.

    Worker processes are *spawned*, not forked: numba's and torch's thread pools do not
    survive a fork. An exception inside one item never stops the others.
    """

    def __init__(self, config: LocalConfig) -> None:
        self.workers = config.workers

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        """``items`` is consumed lazily, ``workers`` at a time: the driver claims a run
        only when a worker is free for it, so concurrent drivers share a study's runs."""
        if self.workers == 1:
            for item in items:
                try:
                    yield item, fn(item)
                except Exception as exc:
                    yield item, exc
            return
        ctx = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(
            max_workers=self.workers, mp_context=ctx, initializer=start_worker, initargs=(self.workers, os.getpid())
        )
        try:
            pending = iter(items)
            futures = {pool.submit(fn, item): item for item in itertools.islice(pending, self.workers)}
            while futures:
                done, _ = wait(futures, return_when=FIRST_COMPLETED)
                for future in done:
                    item = futures.pop(future)
                    error = future.exception()
                    yield item, error if error is not None else future.result()
                    futures.update({pool.submit(fn, nxt): nxt for nxt in itertools.islice(pending, 1)})
        except BaseException:  # interrupted (or the consumer stopped): no orphaned workers
            for process in list(getattr(pool, "_processes", {}).values()):  # the stdlib has no public
                process.terminate()  # terminate before Python 3.14's terminate_workers()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown()


def start_worker(workers: int, driver: int) -> None:
    """A pool worker's setup: its share of the cores, and an exit when its driver dies."""
    share_cores(workers)
    exit_with_parent(driver)


def exit_with_parent(parent: int, every_s: float = 1.0) -> None:
    """Exit this process soon after ``parent`` dies, even by ``kill -9`` (which runs no
    cleanup in the parent): a daemon thread polls the parent's pid, because an orphan
    is re-parented and ``os.getppid()`` changes. Portable, unlike Linux's PDEATHSIG."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every_s)
        os._exit(1)

    threading.Thread(target=watch, name="callosum-parent-watch", daemon=True).start()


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

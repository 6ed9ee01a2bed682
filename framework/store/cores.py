"""Cores lent between the worker processes of one machine (issue 31).

The local executor gives each of its W workers cores / W of numba's threads, so that W
planners at once do not oversubscribe the machine. But a worker that waits on another's
training (a seed row's lock, :func:`~callosum.framework.store.cache.build_lock`) computes
nothing, and the worker it waits for planned its relabelling rounds on one core of two.
So a waiting worker marks its threads as lent (:func:`lending`: a marker file named by
its process id) and a worker about to plan a batch borrows them (:func:`borrowing`: its
own threads plus every live lender's, at most numba's ``NUMBA_NUM_THREADS``). A planner's
trajectories do not depend on its thread count (tests/test_cores.py), so borrowing
changes when results come, never what they are.

Cores belong to the machine, not to a cache: the markers live in a folder of this
machine's temporary directory, one per user (:func:`default_folder`), so two studies on
one machine lend to each other and a cache shared over the network lends nothing
across machines. Markers of processes that are gone (killed) are ignored and removed.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator

from callosum.framework.store.claims import process_alive


def default_folder() -> Path:
    """Where this machine's markers are: ``callosum-cores-UID`` in the temporary directory."""
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"callosum-cores-{uid}"


@contextlib.contextmanager
def lending(threads: int | None = None, folder: Path | None = None) -> Iterator[None]:
    """While inside, this process's ``threads`` (default: its numba threads) are lent to
    the other workers on this machine; the marker is removed on the way out."""
    if threads is None:
        import numba

        threads = numba.get_num_threads()
    folder = folder or default_folder()
    marker = folder / f"{os.getpid()}.lent"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        marker.write_text(str(threads))
    except OSError:  # an unwritable temporary folder: nothing is lent, nothing breaks
        yield
        return
    try:
        yield
    finally:
        marker.unlink(missing_ok=True)


def lent(folder: Path | None = None) -> int:
    """The threads other live processes lend now (the markers of dead ones removed)."""
    folder = folder or default_folder()
    total = 0
    for marker in folder.glob("*.lent") if folder.is_dir() else ():
        try:
            pid, threads = int(marker.stem), int(marker.read_text() or 0)
        except (OSError, ValueError):  # being written or removed just now, or not ours
            continue
        if pid == os.getpid():
            continue
        if not process_alive(pid):
            marker.unlink(missing_ok=True)
            continue
        total += max(0, threads)
    return total


@contextlib.contextmanager
def borrowing(folder: Path | None = None) -> Iterator[int]:
    """numba's threads raised, while inside, by what other workers lend now (at most
    ``NUMBA_NUM_THREADS``); yields the count used, and restores the old one after."""
    import numba

    own = numba.get_num_threads()
    threads = min(own + lent(folder), int(numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]  # set at import
    if threads == own:
        yield own
        return
    numba.set_num_threads(threads)
    try:
        yield threads
    finally:
        numba.set_num_threads(own)

"""The cache folder's advisory file locks (POSIX ``flock``; elsewhere, none): one builder
of an entry or a row at a time, the others waiting, or told at once that it is busy."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any, Callable, Iterator

from callosum.framework.store.cores import lending


@contextlib.contextmanager
def file_lock(
    path: Path, while_waiting: Callable[[Callable[[], bool]], None] | None = None, lend: bool = False
) -> Iterator[None]:
    """An exclusive lock on ``path``. When another process holds it: ``while_waiting(free)``
    first (``free()`` takes the lock if it has come free since, and says so), then wait,
    lending this process's numba threads meanwhile where ``lend``
    (:func:`~callosum.framework.store.cores.lending`)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        if not try_flock(fh):  # held elsewhere
            taken = False

            def free() -> bool:
                nonlocal taken
                taken = taken or try_flock(fh)
                return taken

            if while_waiting is not None:
                while_waiting(free)
            if not taken:
                with lending() if lend else contextlib.nullcontext():
                    fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def try_flock(fh: Any) -> bool:
    """Take the lock of the open file ``fh`` if it is free now (True: taken)."""
    import fcntl

    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


@contextlib.contextmanager
def try_lock(path: Path) -> Iterator[bool]:
    """Yield True holding ``path``'s lock, False when another process holds it now."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield True
        return
    with open(path, "a") as fh:
        if not try_flock(fh):
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)

"""Writes that meet a busy or full database: retried with backoff (:func:`retrying`), so a
lock held past the busy timeout costs time, not results, and a full disk ends in one
line (:class:`~callosum.framework.store.errors.DatabaseFull`); and when this process
found a database locked (:class:`LockWatch`), which claims do not count against another
driver's heartbeat."""

from __future__ import annotations

import random
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

from sqlalchemy import Engine, exc

from callosum.framework.store.errors import DatabaseFull

WRITE_RETRY_S = 3600.0  # past the busy timeout (engines.py), the retry loop backs off this long before it gives up
FULL_RETRY_S = 60.0  # a write that finds the database's disk full is retried this long (space may be freed)
LOCK_SPAN_S = 1.0  # a write that waited this long found the database locked (see LockWatch)
T = TypeVar("T")


def retrying(write: Callable[[], T], *, deadline_s: float | None = None, say: Callable[[str], None] | None = None) -> T:
    """``write()``, retried with exponential backoff (capped at 10 s, with jitter) while the
    database is locked or a concurrent writer won a race (a unique key inserted at once,
    a serialisation failure): a lock held past the busy timeout costs time, not results.
    A disk too full for the write is retried for :data:`FULL_RETRY_S` (at most until the
    deadline): then :class:`DatabaseFull`, in one line."""
    start = time.monotonic()
    deadline = start + (WRITE_RETRY_S if deadline_s is None else deadline_s)
    delay, conflicts, noted_full = 0.05, 0, False
    while True:
        try:
            return write()
        except (exc.OperationalError, exc.IntegrityError) as error:
            conflicts += isinstance(error, exc.IntegrityError)
            said = (str(error.orig).strip().splitlines() or [type(error.orig).__name__])[0]
            full = _disk_full(error)
            full_until = min(deadline, start + FULL_RETRY_S)
            if full and time.monotonic() + delay > full_until:
                raise DatabaseFull(f"{said}; retried for {time.monotonic() - start:.0f} s") from None
            if not (full or _transient(error)) or conflicts > 3 or time.monotonic() + delay > deadline:
                raise
            if not full:
                (say or _warn)(f"database busy ({said}); retrying in {delay:.1f} s")
            elif not noted_full:  # once: the retries end in one line either way
                (say or _warn)(f"database full ({said}); retrying for up to {full_until - start:.0f} s")
                noted_full = True
            time.sleep(delay * (1 + random.random() / 2))
            delay = min(delay * 2, 10.0)


def _transient(error: exc.DBAPIError) -> bool:
    said = str(error.orig).lower()
    if isinstance(error, exc.IntegrityError):
        return "unique" in said or "duplicate" in said
    return any(s in said for s in ("locked", "busy", "could not serialize", "deadlock"))


def _disk_full(error: exc.DBAPIError) -> bool:
    """SQLite's SQLITE_FULL, PostgreSQL's disk_full (53100) and ENOSPC as drivers word them."""
    said = str(error.orig).lower()
    code = getattr(error.orig, "sqlstate", None) or getattr(error.orig, "pgcode", None)
    return code == "53100" or any(s in said for s in ("disk is full", "disk full", "no space left", "could not extend"))


def _warn(message: str) -> None:
    print(message, file=sys.stderr)


class LockWatch:
    """When this process found one database locked, as wall-clock spans: a write waited
    on it (:data:`LOCK_SPAN_S` or longer), failed on it, or is still waiting. A lock
    that blocked this process's writes blocked every driver's heartbeat as well, so the
    claims (:mod:`~callosum.framework.store.claims`) do not count that time against
    another driver's heartbeat."""

    def __init__(self) -> None:
        self.guard = threading.Lock()
        self.spans: deque[tuple[float, float]] = deque(maxlen=1000)
        self.waiting: dict[int, float] = {}  # writes in progress: since when
        self.blocked_since: float | None = None  # a write failed on the lock and none succeeded since

    @contextmanager
    def write(self) -> Iterator[None]:
        token, start = object(), time.time()
        with self.guard:
            self.waiting[id(token)] = start
        try:
            yield
        except exc.OperationalError as error:
            if _transient(error):
                with self.guard:
                    self.blocked_since = start if self.blocked_since is None else min(self.blocked_since, start)
            raise
        else:
            end = time.time()
            with self.guard:
                since = start if self.blocked_since is None else min(self.blocked_since, start)
                self.blocked_since = None
                if end - since >= LOCK_SPAN_S:
                    self.spans.append((since, end))
        finally:
            with self.guard:
                del self.waiting[id(token)]

    def locked(self, since: float, until: float) -> float:
        """Seconds of ``[since, until]`` this process found the database locked."""
        with self.guard:
            spans = [*self.spans, *((start, until) for start in self.waiting.values())]
            if self.blocked_since is not None:
                spans.append((self.blocked_since, until))
        total, reached = 0.0, since
        for start, end in sorted(spans):
            start, end = max(start, reached), min(end, until)
            if end > start:
                total, reached = total + end - start, end
        return total


_WATCHES: dict[str, LockWatch] = {}


def lock_watch(engine: Engine) -> LockWatch:
    """The lock watch of ``engine``'s database (shared by engines on one URL)."""
    return _WATCHES.setdefault(engine.url.render_as_string(hide_password=False), LockWatch())

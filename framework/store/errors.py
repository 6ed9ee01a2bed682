"""The results database's errors, each said in one line (a URL shown without its password)."""

from __future__ import annotations

from typing import Any


class DatabaseError(Exception):
    """A database that cannot be used as given, in one line; ``exit_code`` 2 for a bad URL
    or file, 1 for a server that does not answer (it may answer later)."""

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


class MissingDatabase(DatabaseError, FileNotFoundError):
    """Reading a SQLite database that does not exist (reading never creates one)."""


class DatabaseFull(DatabaseError):
    """A write the database's disk had no room for, retried for :data:`~callosum.framework.store.retry.FULL_RETRY_S`
    (exit code 1: it works again once space is freed); ``cause`` says what the database
    said and how long it was retried, ``then`` what to do."""

    def __init__(self, cause: str, then: str = "free space and run again") -> None:
        super().__init__(f"the database's disk is full ({cause}); {then}", exit_code=1)
        self.cause = cause


class ClaimLost(Exception):
    """This driver's claim on a run was taken over (it was thought dead), or the run was
    recorded meanwhile by another driver: its result is not recorded, and its attempt's
    artifacts are not moved into place."""


def shown_url(url: Any) -> str:
    """The URL as said in messages: its password hidden."""
    return url.render_as_string(hide_password=True)

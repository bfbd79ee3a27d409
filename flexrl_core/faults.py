"""Faults of the machine, told apart from faults of the run (issue 24).

A full disk, an I/O error or a database that cannot be written is not the run's fault: the
run must stay resumable from its last good checkpoint, and the error must say how to go
on. A NaN (``diverged``) or a bug (``failed``) is the run's, and stays final.
"""

from __future__ import annotations

import errno
import sqlite3

_OS_ERRNOS = {
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is exceeded",
    errno.EIO: "an I/O error",
    errno.EROFS: "the file system is read-only",
    errno.ENOMEM: "out of memory",
}
_SQLITE_MESSAGES = {
    "database or disk is full": "the disk is full",
    "disk i/o error": "an I/O error",
    "attempt to write a readonly database": "the database is read-only",
    "unable to open database file": "the database cannot be opened",
}


def environment_fault(exc: BaseException) -> str | None:
    """What went wrong with the machine, in words, if ``exc`` (or its cause) is a fault of
    the machine rather than of the run; ``None`` otherwise."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in _OS_ERRNOS:
            return f"{_OS_ERRNOS[e.errno]} ({e.strerror or e})"
        if isinstance(e, sqlite3.OperationalError):
            text = str(e).lower()
            for message, what in _SQLITE_MESSAGES.items():
                if message in text:
                    return f"{what} ({e})"
        if isinstance(e, MemoryError):
            return "out of memory"
        e = e.__cause__ or e.__context__
    return None


class EnvironmentFaultError(RuntimeError):
    """A run stopped by a fault of the machine; it can be resumed once that is fixed."""

    def __init__(self, what: str, episode: int) -> None:
        super().__init__(f"{what} in episode {episode}")
        self.what, self.episode = what, episode

"""One recorder per session file: the rig's own lock, beside the file.

HDF5's file locking can be off (``HDF5_USE_FILE_LOCKING=FALSE``, common on NFS), and then two
writers of one file both succeed and destroy each other's takes. The rig therefore takes an
exclusive ``flock`` on ``<session>.lock`` before it opens a session for writing, whatever
HDF5's setting. The kernel releases it when the process dies (even by SIGKILL), so a stale
lock file never blocks a resume; the file itself is left in place (removing a locked file
would let a third process lock a new one beside it). It holds the recorder's pid and host.
"""

from __future__ import annotations

import fcntl
import os
import socket
from pathlib import Path

from visemecap.errors import InputError

__all__ = ["SessionLock", "lock_path", "recorder_of"]

# lock files this process holds: its own reader (resume reads the file first) must not be
# refused by its own lock
_HELD: set[str] = set()


def lock_path(session) -> Path:
    """The lock file of a session file: ``<session>.lock`` beside it (symlinks resolved, so
    two names of one file share one lock)."""
    p = Path(session).resolve()
    return p.with_name(p.name + ".lock")


def _holder(fd: int) -> str:
    os.lseek(fd, 0, os.SEEK_SET)
    text = os.read(fd, 256).decode("utf-8", "replace").split()
    return f"pid {text[0]} on {text[1]}" if len(text) >= 2 else "a process that left no pid"


class SessionLock:
    """An exclusive lock on a session file, held until :meth:`release` or process death."""

    def __init__(self, path: Path, fd: int):
        self.path, self._fd = path, fd

    @classmethod
    def acquire(cls, session) -> SessionLock:
        """Lock ``session`` for writing; InputError (exit 3) naming the other recorder's pid
        when another process holds it."""
        path = lock_path(session)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise InputError(f"{path}: cannot create the session's lock file: {exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            who = _holder(fd)
            os.close(fd)
            raise InputError(
                f"{session}: another recorder ({who}) is writing this session; one "
                f"recorder per session file: wait until it ends, or record to another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()} {socket.gethostname()}\n".encode(), 0)
        _HELD.add(str(path))
        return cls(path, fd)

    def release(self) -> None:
        """Unlock (the lock file stays; it is empty of meaning once unlocked)."""
        if self._fd < 0:
            return
        _HELD.discard(str(self.path))
        os.close(self._fd)  # closing the only descriptor releases the flock
        self._fd = -1


def recorder_of(session) -> str | None:
    """Who is recording ``session`` right now ("pid N on HOST"), or None. Never creates the
    lock file; a lock held by this process does not count."""
    path = lock_path(session)
    if str(path) in _HELD:
        return None
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return _holder(fd)
    finally:
        os.close(fd)  # also releases the shared lock taken when nobody records
    return None

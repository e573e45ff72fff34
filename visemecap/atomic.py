"""Atomic file replacement: a file is either its old whole self or its new whole self.

Every file the project writes over (analysis files, CSV exports, libraries, camera models,
simulator truth) goes through :func:`atomic_path` or :func:`atomic_open`: the new content is
written to a temporary file in the same folder (same file system, so the rename is atomic),
fsynced, renamed over the target with :func:`os.replace` and the folder fsynced, so a crash
at any point leaves either the old file or the new one, never a half-written one. On an
error the temporary file is removed and the target is untouched.

Temporary files are named ``.NAME.PID.RANDOM.tmp`` (or ``.NAME.PID.RANDOM.tmp.EXT`` for writers
that need an extension) beside the target;
:func:`remove_stale_temp_files` removes those whose writer process is gone.
"""

from __future__ import annotations

import contextlib
import errno
import glob
import os
import secrets
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_open", "atomic_path", "atomic_symlink", "remove_stale_temp_files"]


def _temp_name(path: Path, suffix: str = "") -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp{suffix}")


def _fsync_path(path: Path, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if directory else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(
    path, *, overwrite: bool = True, fsync: bool = True, suffix: str = ""
) -> Iterator[Path]:
    """A temporary path to write the new ``path`` to; it replaces ``path`` on a clean exit.

    The temporary file exists (empty, permissions from the umask) when the block starts; the
    block writes it by any means (``h5py.File(tmp, "w")``, ``np.savez`` of an open file, ...)
    and must have closed it when the block ends.

    Parameters
    ----------
    path : the file to create or replace.
    overwrite : if False the commit never replaces an existing file (``os.link``, atomic):
        when ``path`` appeared meanwhile, FileExistsError is raised with ``filename2`` the
        temporary file, which is then left in place so the work is not lost.
    fsync : fsync the file before and its folder after the rename (survives power loss,
        not only a crash of this process); False for files that can be regenerated.
    suffix : ending of the temporary file's name (e.g. ``".svg"``), for writers that choose
        the format by the name's extension.

    Raises
    ------
    FileExistsError
        ``overwrite`` is False and ``path`` exists at the commit.
    OSError
        the folder is missing or not writable (nothing is left behind).
    """
    path = Path(path)
    tmp = _temp_name(path, suffix)
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        yield tmp
        if fsync:
            _fsync_path(tmp)
        if overwrite:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)
            except FileExistsError:
                raise FileExistsError(
                    errno.EEXIST,
                    "exists already; the new content is kept",
                    str(path),
                    None,
                    str(tmp),
                ) from None
            os.unlink(tmp)
        if fsync:
            _fsync_path(path.parent, directory=True)
    except FileExistsError as exc:
        if exc.filename2 != str(tmp):
            tmp.unlink(missing_ok=True)
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_open(path, mode: str = "w", *, fsync: bool = True, **open_kwargs) -> Iterator:
    """An open file (``mode`` ``"w"`` or ``"wb"``, ``open_kwargs`` passed to :func:`open`)
    whose content replaces ``path`` when the block ends without an error."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes a whole new file: mode 'w' or 'wb', got {mode!r}")
    with atomic_path(path, fsync=fsync) as tmp, open(tmp, mode, **open_kwargs) as fh:
        yield fh


def atomic_symlink(target, link) -> None:
    """Point the symbolic link ``link`` at ``target``, replacing any link there atomically
    (a reader sees the old link or the new one, never none)."""
    link = Path(link)
    tmp = _temp_name(link)
    os.symlink(target, tmp)
    try:
        os.replace(tmp, link)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def remove_stale_temp_files(path) -> list[Path]:
    """Remove the temporary files of ``path`` left by writers that died before their commit
    (their process is gone); returns what was removed. Call it holding whatever lock keeps
    other writers of ``path`` out."""
    path = Path(path)
    removed = []
    for p in path.parent.glob(f".{glob.escape(path.name)}.*.tmp*"):
        pid = p.name[len(path.name) + 2 :].split(".")[0]
        try:
            os.kill(int(pid), 0)
        except (ValueError, ProcessLookupError):
            p.unlink(missing_ok=True)
            removed.append(p)
        except PermissionError:  # alive, another user's
            pass
    return removed

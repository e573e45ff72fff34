"""Checking a command's output paths before any work: an output never overwrites a file
without ``--force``, never lands on one of the command's own inputs, never writes through a
symlink, and two outputs of one command are never the same file.

Write the checked paths through :mod:`visemecap.atomic` (``overwrite=force``), so that a
file appearing meanwhile is not replaced either.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

from visemecap.atomic import atomic_path
from visemecap.errors import InputError

__all__ = ["STDOUT", "check_outputs", "is_stdout", "make_output_folder", "output_file", "take_file"]

#: the file name meaning standard output, wherever a command writes one file
STDOUT = "-"


def _same(a: Path, b: Path) -> bool:
    if a.exists() and b.exists():
        return os.path.samefile(a, b)  # hard links and bind mounts too
    return a.resolve() == b.resolve()


def is_stdout(path) -> bool:
    """Whether an output option names standard output (``-``)."""
    return path is not None and str(path) == STDOUT


def make_output_folder(path, option: str = "--out") -> Path:
    """The output folder ``path``, created with its parents if missing; InputError (exit 3)
    when it or one of its parents is a file, or it cannot be created."""
    path = Path(path)
    for p in (path, *path.parents):
        if p.exists() and not p.is_dir():
            what = "is a file" if p == path else f"is inside {p}, which is a file"
            raise InputError(f"{option} {path}: {what}; expected a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot create the folder ({exc.strerror})") from None
    return path


def take_file(folder, take_id: str, suffix: str) -> Path:
    """``folder/<take_id><suffix>``, the file of one take in an export folder; InputError when
    the id (read from a file, so possibly damaged or crafted) would name a file elsewhere: a
    path separator, a leading dot (``..``, hidden files), control characters or nothing."""
    bad = (
        not take_id
        or take_id.startswith(".")
        or any(c in take_id for c in "/\\")
        or any(ord(c) < 32 for c in take_id)
    )
    if bad:
        raise InputError(
            f"take id {take_id!r} cannot be a file name (path separators, a leading dot or "
            f"control characters); the file holding it is damaged or was not written by visemecap"
        )
    return Path(folder) / f"{take_id}{suffix}"


def check_outputs(outputs: dict[str, Path | None], inputs=(), *, force: bool = False) -> None:
    """Refuse output paths that would destroy something (InputError, exit 3).

    Parameters
    ----------
    outputs : option name (e.g. ``"--out"``) -> path, or None when the option was not given;
        ``-`` (standard output) is not a path and is skipped (at most one output may be it).
    inputs : paths the command reads (None entries are skipped).
    force : allow replacing an existing regular file that is not an input.

    Raises
    ------
    InputError
        an output is a symlink (even with ``force``: replace the link's target by naming
        it), an existing file without ``force``, not a regular file, one of ``inputs``,
        the same file as another output, or in a missing folder.
    """
    given = {opt: Path(p) for opt, p in outputs.items() if p is not None and not is_stdout(p)}
    if sum(is_stdout(p) for p in outputs.values()) > 1:
        raise InputError("only one output can be standard output ('-')")
    sources = [Path(p) for p in inputs if p is not None]
    seen: dict[Path, str] = {}
    for opt, path in given.items():
        if path.is_symlink():
            raise InputError(
                f"{opt} {path}: is a symbolic link; outputs are never written through a link "
                f"(name the file it points to, {path.resolve()}, if that is what you mean)"
            )
        for src in sources:
            if _same(path, src):
                raise InputError(f"{opt} {path}: is one of this command's inputs ({src})")
        key = path.resolve()
        if key in seen:
            raise InputError(f"{opt} {path}: is also given as {seen[key]}; outputs must differ")
        seen[key] = opt
        if not path.parent.is_dir():
            raise InputError(f"{opt} {path}: no such folder {path.parent}")
        if path.exists():
            if not path.is_file():
                raise InputError(f"{opt} {path}: exists and is not a regular file")
            if not force:
                raise InputError(f"{opt} {path}: already exists; pass --force to replace it")


@contextlib.contextmanager
def output_file(path, *, force: bool = False, suffix: str = "") -> Iterator[Path]:
    """A temporary path to write one output to, committed when the block ends cleanly.

    For ``-`` the file's bytes then go to standard output; otherwise it is renamed onto
    ``path`` (:func:`visemecap.atomic.atomic_path`; never replacing a file that appeared
    meanwhile unless ``force``). Check the path with :func:`check_outputs` before the work.

    Parameters
    ----------
    path : the output option's value (a path, or ``-``).
    force : replace an existing ``path``.
    suffix : extension the temporary file ends with (``".png"``), for writers that choose the
        format by the name.
    """
    if is_stdout(path):
        with tempfile.TemporaryDirectory(prefix="visemecap-stdout-") as d:
            tmp = Path(d) / f"output{suffix}"
            yield tmp
            sys.stdout.flush()
            with open(tmp, "rb") as fh:
                shutil.copyfileobj(fh, sys.stdout.buffer)
            sys.stdout.buffer.flush()
        return
    try:
        with atomic_path(path, overwrite=force, suffix=suffix) as tmp:
            yield tmp
    except FileExistsError:
        raise InputError(f"{path}: appeared meanwhile; not replaced (pass --force)") from None

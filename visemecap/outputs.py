"""Checking a command's output paths before any work: an output never overwrites a file
without ``--force``, never lands on one of the command's own inputs, never writes through a
symlink, and two outputs of one command are never the same file.

Write the checked paths through :mod:`visemecap.atomic` (``overwrite=force``), so that a
file appearing meanwhile is not replaced either.
"""

from __future__ import annotations

import os
from pathlib import Path

from visemecap.errors import InputError

__all__ = ["check_outputs"]


def _same(a: Path, b: Path) -> bool:
    if a.exists() and b.exists():
        return os.path.samefile(a, b)  # hard links and bind mounts too
    return a.resolve() == b.resolve()


def check_outputs(outputs: dict[str, Path | None], inputs=(), *, force: bool = False) -> None:
    """Refuse output paths that would destroy something (InputError, exit 3).

    Parameters
    ----------
    outputs : option name (e.g. ``"--out"``) -> path, or None when the option was not given.
    inputs : paths the command reads (None entries are skipped).
    force : allow replacing an existing regular file that is not an input.

    Raises
    ------
    InputError
        an output is a symlink (even with ``force``: replace the link's target by naming
        it), an existing file without ``force``, not a regular file, one of ``inputs``,
        the same file as another output, or in a missing folder.
    """
    given = {opt: Path(p) for opt, p in outputs.items() if p is not None}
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

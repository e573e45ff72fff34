"""CSV output of the export commands: a stream that is complete or absent, and RFC 4180 fields."""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

from visemecap.atomic import atomic_open
from visemecap.errors import InputError


@contextlib.contextmanager
def open_output(out: str | None, force: bool = False):
    """A text stream for CSV output: standard output, or ``out`` written to a temporary file
    beside it and renamed into place only when complete (never a half-written CSV)."""
    if out is None:
        try:
            yield sys.stdout
            sys.stdout.flush()
        except BrokenPipeError:  # e.g. piped into `head`: stop quietly, as Unix tools do
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return
    path = Path(out)
    if path.exists() and not force:
        raise InputError(f"{path}: already exists; pass --force to overwrite it")
    if not path.parent.is_dir():
        raise InputError(f"{path.parent}: no such folder for --out")
    with atomic_open(path, "w", newline="", encoding="utf-8") as fh:
        yield fh


def csv_field(text: str) -> str:
    """One CSV field, quoted only when it needs it (RFC 4180)."""
    if any(c in text for c in ',"\r\n'):
        return '"' + text.replace('"', '""') + '"'
    return text

"""CSV output of the export commands: a stream that is complete or absent, and RFC 4180 fields."""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

from visemecap.atomic import atomic_path
from visemecap.errors import InputError
from visemecap.outputs import check_outputs, is_stdout


@contextlib.contextmanager
def open_output(out: str | None, force: bool = False, inputs=()):
    """A text stream for CSV output: standard output (``out`` None or ``-``), or ``out``
    written to a temporary file beside it and renamed into place only when complete (never a
    half-written CSV). ``out``
    is refused when it exists (unless ``force``), is one of ``inputs`` or a symbolic link
    (:func:`visemecap.outputs.check_outputs`)."""
    if out is None or is_stdout(out):
        try:
            yield sys.stdout
            sys.stdout.flush()
        except BrokenPipeError:  # e.g. piped into `head`: stop quietly, as Unix tools do
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return
    path = Path(out)
    check_outputs({"--out": path}, inputs, force=force)
    try:
        with (
            atomic_path(path, overwrite=force) as tmp,
            open(tmp, "w", newline="", encoding="utf-8") as fh,
        ):
            yield fh
    except FileExistsError:
        raise InputError(f"{path}: appeared meanwhile; not replaced (pass --force)") from None


def csv_field(text: str) -> str:
    """One CSV field, quoted only when it needs it (RFC 4180)."""
    if any(c in text for c in ',"\r\n'):
        return '"' + text.replace('"', '""') + '"'
    return text

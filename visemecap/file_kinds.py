"""The project's HDF5 file kinds, their format versions, and opening one safely.

Two file formats, each with its own version (raised when that format changes in a way an
older reader cannot read):

- ``visemecap.raw``, :data:`RAW_FORMAT_VERSION`: the raw session, written by the rig
  (``visemecap.rig.session_file``);
- ``visemecap.analysis``, :data:`ANALYSIS_FORMAT_VERSION`: the analysis file, written by the
  toolkit (``visemecap.toolkit.analysis_file``).

Every reader opens files through :func:`open_visemecap_file`, which refuses a file of a newer
version of its format than this software reads (InputError, exit 3, naming both versions and
telling to upgrade visemecap).
"""

from __future__ import annotations

from pathlib import Path

import h5py

from visemecap import __version__
from visemecap.errors import InputError

__all__ = [
    "ANALYSIS_FORMAT",
    "ANALYSIS_FORMAT_VERSION",
    "HDF5_SIGNATURE",
    "RAW_FORMAT",
    "RAW_FORMAT_VERSION",
    "DAMAGE_ERRORS",
    "check_format_version",
    "damaged_file_error",
    "file_format",
    "open_visemecap_file",
]

RAW_FORMAT = "visemecap.raw"
ANALYSIS_FORMAT = "visemecap.analysis"
#: version of the raw session format this software writes and the newest it reads
RAW_FORMAT_VERSION = 1
#: version of the analysis file format this software writes and the newest it reads
ANALYSIS_FORMAT_VERSION = 1
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"

_WHAT = {RAW_FORMAT: "a raw session file", ANALYSIS_FORMAT: "an analysis file"}
#: the commands that read each kind (what a user is told when a command gets the other kind)
_READ_WITH = {
    RAW_FORMAT: "`rig inspect`, `rig export`, `toolkit reconstruct` or `toolkit labels auto --raw`",
    ANALYSIS_FORMAT: "`toolkit inspect`, `toolkit export` or `toolkit labels`",
}


def _format_versions() -> dict[str, int]:
    # read at call time, so each format's constant is the one place its version is stated
    return {RAW_FORMAT: RAW_FORMAT_VERSION, ANALYSIS_FORMAT: ANALYSIS_FORMAT_VERSION}


def check_format_version(path, fmt: str, version) -> int:
    """``version`` (the file's ``format_version``) as an int, or InputError when this
    software cannot read it: newer than :data:`RAW_FORMAT_VERSION` /
    :data:`ANALYSIS_FORMAT_VERSION` (upgrade visemecap), or missing / below 1 (not written
    by visemecap)."""
    reads = _format_versions()[fmt]
    try:
        v = None if version is None else int(version)
    except (TypeError, ValueError):
        v = None
    if v is not None and v > reads:
        raise InputError(
            f"{path}: {_WHAT[fmt]} with format_version {v} is not supported by visemecap "
            f"{__version__}, which reads {fmt} up to version {reads}; upgrade visemecap to "
            f"read it"
        )
    if v is None or v < 1:
        raise InputError(
            f"{path}: {_WHAT[fmt]} with format_version {version!r}, which no visemecap "
            f"writes (this one reads versions 1 to {reads}); the file was written by "
            f"another program or damaged"
        )
    return v


def open_visemecap_file(path, expected_format: str | None = None, mode: str = "r") -> h5py.File:
    """Open one of our HDF5 files, turning every way it can be wrong into an :class:`InputError`.

    Parameters
    ----------
    path : file to open.
    expected_format : :data:`RAW_FORMAT` or :data:`ANALYSIS_FORMAT`; None accepts either.
    mode : ``"r"`` or ``"r+"``.

    Raises
    ------
    InputError
        missing, not a file, not HDF5 (e.g. a text file), truncated or corrupt, locked by a
        writer (a live rig), HDF5 without our ``format`` attribute, the other format, or a
        newer ``format_version`` of its format than this software reads.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if not path.is_file():
        raise InputError(f"{path}: not a file")
    with open(path, "rb") as fh:
        head = fh.read(8)
    if head != HDF5_SIGNATURE:
        raise InputError(
            f"{path}: not an HDF5 file (no HDF5 signature): expected a visemecap "
            f"raw session or analysis file (.h5)"
        )
    try:
        f = h5py.File(path, mode)
    except OSError as exc:
        msg = str(exc)
        if "truncated file" in msg:
            raise InputError(
                f"{path}: truncated HDF5 file (an incomplete copy or download?): {msg}"
            ) from None
        if "lock file" in msg or "errno = 11" in msg:
            raise InputError(
                f"{path}: the file is open for writing by another process (probably a rig "
                f"recording right now); HDF5 does not allow reading it until the writer closes "
                f"it. Use the rig's live status display, or wait until the session ends."
            ) from None
        raise InputError(
            f"{path}: corrupt or unreadable HDF5 file: {msg} (if a rig is "
            f"recording it right now with HDF5 file locking off, wait until the "
            f"session ends)"
        ) from None
    try:
        fmt = f.attrs.get("format")
        if isinstance(fmt, bytes):
            fmt = fmt.decode("utf-8", "replace")
        if fmt not in _WHAT:
            raise InputError(
                f"{path}: an HDF5 file but not a visemecap file (root attribute "
                f"'format' is {fmt!r}, expected {RAW_FORMAT!r} or {ANALYSIS_FORMAT!r})"
            )
        if expected_format is not None and fmt != expected_format:
            raise InputError(
                f"{path}: this is {_WHAT[fmt]}, expected {_WHAT[expected_format]}; "
                f"{_WHAT[fmt]} is read by {_READ_WITH[fmt]}"
            )
        check_format_version(path, fmt, f.attrs.get("format_version"))
    except InputError:
        f.close()
        raise
    except Exception as exc:  # corrupt root object header or attributes
        f.close()
        raise InputError(
            f"{path}: corrupt HDF5 file (cannot read root attributes: {exc})"
        ) from None
    return f


#: what reading a damaged file's metadata raises (h5py and NumPy on a missing or retyped
#: attribute, dataset or group); readers turn these into :func:`damaged_file_error`
DAMAGE_ERRORS = (KeyError, OSError, ValueError, TypeError, IndexError, AttributeError)


def damaged_file_error(path, what: str, exc: BaseException) -> InputError:
    """The InputError (exit 3) for ``what`` (e.g. "raw session file") whose metadata cannot
    be read: the low-level reason in words, no exception class names."""
    reason = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
    reason = reason.strip().strip("'\"") or "an unreadable item"
    return InputError(
        f"{path}: damaged {what}: {reason}; the file was corrupted or not written by "
        f"visemecap (a copy from before the damage, or `rig repair` for a raw session a "
        f"failed writer left, may recover it)"
    )


def file_format(path) -> str:
    """:data:`RAW_FORMAT` or :data:`ANALYSIS_FORMAT` for a valid file, else InputError."""
    with open_visemecap_file(path) as f:
        fmt = f.attrs["format"]
        return fmt.decode("utf-8") if isinstance(fmt, bytes) else str(fmt)

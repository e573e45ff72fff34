"""Recovering a raw session file whose writer failed (disk full, file-size limit, I/O error).

When a write fails, HDF5 may already have written the superblock with the file's new end of
file (the space it had allocated) while the data behind it never reached the disk: the file is
shorter than its stored end of file and HDF5 refuses to open it ("truncated file"). Everything
the writer had flushed before lies below the real end of the file, so a copy extended with
zeros to the stored end of file opens again; the zero bytes are rows that were never
finished, which the reader's row validation trims (a take is only complete once its end row,
written after its data, is on disk).

:func:`repair_session` never touches the original: it writes a repaired copy through
:func:`visemecap.atomic.atomic_path` and checks that the copy reads as a raw session.

The copy's takes are then checked against their checksums (:mod:`.digests`). Only verified
takes and unverified takes whose rows read (a take cut off by a crash, a file from before
checksums) are kept as they were; a damaged take is withdrawn in the copy: its end row says
``aborted`` with the reason "withdrawn by rig repair: damaged on disk (...)", so that no
analysis takes it (its rows stay in the copy: an HDF5 table cannot lose rows in its middle
without being rewritten, and a lab may still want to look at them).
"""

from __future__ import annotations

import os
import shutil
import struct
from dataclasses import dataclass
from pathlib import Path

from visemecap.atomic import atomic_path
from visemecap.errors import InputError
from visemecap.file_kinds import HDF5_SIGNATURE

from .reader import RawSession
from .tables import as_str

__all__ = ["RepairReport", "repair_session", "stored_end_of_file"]

#: offsets at which HDF5 looks for the superblock (0, then 512 doubling: a user block)
_SUPERBLOCK_OFFSETS = (0, 512, 1024, 2048, 4096, 8192)


@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair_session` did.

    Attributes
    ----------
    original_bytes : size of the original file (bytes).
    stored_eof : end of file its superblock records (bytes, absolute).
    repaired_bytes : size of the repaired copy (bytes).
    complete_takes : ids of the takes complete in the repaired copy.
    incomplete_takes : ids of takes begun but never ended (cut off by the failure).
    verified_takes : ids of takes whose every checksum matched (kept).
    unverified_takes : ids of takes without checksums whose rows read (kept).
    damaged_takes : ids of takes whose bytes did not match their checksums (withdrawn).
    """

    original_bytes: int
    stored_eof: int
    repaired_bytes: int
    complete_takes: tuple[str, ...]
    incomplete_takes: tuple[str, ...]
    verified_takes: tuple[str, ...] = ()
    unverified_takes: tuple[str, ...] = ()
    damaged_takes: tuple[str, ...] = ()


def stored_end_of_file(path) -> int:
    """The end-of-file address (bytes from the start of the file) in an HDF5 superblock.

    Superblock versions 0 and 1 (HDF5's default, earliest format) and 2 and 3 are read; the
    address is relative to the superblock's base address, which is added.

    Raises
    ------
    InputError
        no HDF5 superblock at any of the offsets HDF5 searches, or one too short to read.
    """
    path = Path(path)
    with open(path, "rb") as fh:
        for at in _SUPERBLOCK_OFFSETS:
            fh.seek(at)
            head = fh.read(96)
            if head[:8] == HDF5_SIGNATURE:
                break
        else:
            raise InputError(f"{path}: no HDF5 superblock found; not a repairable HDF5 file")
    version = head[8]
    if version in (0, 1):
        size_offsets = head[13]
        base_at = 24 if version == 0 else 28
    elif version in (2, 3):
        size_offsets = head[9]
        base_at = 12
    else:
        raise InputError(f"{path}: HDF5 superblock version {version} is not known")
    fmt = {4: "<I", 8: "<Q"}.get(size_offsets)
    if fmt is None or len(head) < base_at + 3 * size_offsets:
        raise InputError(f"{path}: damaged HDF5 superblock (size of offsets {size_offsets})")
    (base,) = struct.unpack_from(fmt, head, base_at)
    # v0/v1: base, free-space info, end of file; v2/v3: base, superblock extension, end of file
    (eof,) = struct.unpack_from(fmt, head, base_at + 2 * size_offsets)
    return int(base) + int(eof)


def repair_session(path, out) -> RepairReport:
    """Write a readable copy of a raw session whose writer failed; never modifies ``path``.

    Parameters
    ----------
    path : the damaged raw session file.
    out : where the repaired copy goes; must not exist and must not be ``path``.

    Raises
    ------
    InputError
        ``path`` missing or not HDF5, ``out`` exists or is ``path``, its folder is missing,
        or the copy still does not read as a raw session (the damage is of another kind).
    """
    path, out = Path(path), Path(out)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if out.exists() or out.is_symlink():
        if out.exists() and os.path.samefile(out, path):
            raise InputError(f"{out}: is the file to repair; repair writes a copy elsewhere")
        raise InputError(f"{out}: already exists; the repaired copy goes to a new file")
    if not out.parent.is_dir():
        raise InputError(f"{out.parent}: no such folder for --out")
    size = path.stat().st_size
    eof = stored_end_of_file(path)
    try:
        with atomic_path(out, overwrite=False) as tmp:
            shutil.copyfile(path, tmp)
            if size < eof:  # extend with zeros (sparse) to where HDF5 expects the end
                os.truncate(tmp, eof)
            try:
                with RawSession.open(tmp, verify=False) as s:
                    checks = {c.take_id: c for c in s.verify_all().takes}
                    for t in s.takes:  # every kept take's rows must read, not only the index
                        if checks[t.take_id].status != "damaged":
                            for cam in s.cameras:
                                s.take_frames(t.take_id, cam)
                            s.take_beats(t.take_id)
                damaged = {k: c for k, c in checks.items() if c.status == "damaged"}
                _withdraw(tmp, damaged)
                with RawSession.open(tmp, verify=False) as s:
                    complete = tuple(t.take_id for t in s.takes if t.status == "complete")
                    incomplete = tuple(t.take_id for t in s.takes if t.status == "incomplete")
            except InputError as exc:
                raise InputError(
                    f"{path}: cannot be repaired by extending it to its stored end of file "
                    f"({eof} bytes): {str(exc).replace(str(tmp), 'the copy')}"
                ) from None
    except FileExistsError:
        raise InputError(f"{out}: appeared while repairing; the repaired copy is kept") from None
    except OSError as exc:
        raise InputError(f"{out}: cannot write the repaired copy: {exc}") from None
    return RepairReport(
        original_bytes=size,
        stored_eof=eof,
        repaired_bytes=out.stat().st_size,
        complete_takes=complete,
        incomplete_takes=incomplete,
        verified_takes=tuple(k for k, c in checks.items() if c.status == "ok"),
        unverified_takes=tuple(k for k, c in checks.items() if c.status == "unverified"),
        damaged_takes=tuple(damaged),
    )


def _withdraw(copy: Path, damaged: dict) -> None:
    """Mark each damaged take's end row in the repaired copy as aborted, saying why (only
    the copy is written; a damaged take always has an end row: takes without one have no
    checksums)."""
    if not damaged:
        return
    import h5py

    with h5py.File(copy, "r+") as f:
        ended = f["takes/ended"]
        rows = ended[:]
        for i, tid in enumerate(rows["take_id"]):
            c = damaged.get(as_str(tid))
            if c is None:
                continue
            what = "; ".join(f"{ds} {r}" for ds, r, _why in c.damaged[:3])
            row = rows[i : i + 1].copy()
            row["status"] = "aborted"
            row["reason"] = f"withdrawn by rig repair: damaged on disk ({what})"
            ended[i : i + 1] = row

"""Checksums of a raw session's stored bytes: the ``/digests`` table and how it is checked.

The writer keeps a running CRC-32 (``zlib.crc32``, IEEE 802.3 polynomial) of every column it
appends, over the exact bytes of the rows it writes. At each take's end it writes one row per
dataset into ``/digests`` (dataset path, row range, algorithm, digest) in the flush that writes
the take's end row; session-level datasets (``/rig_config_toml``, the segment rows, attribute
sets) get one when written, and every finished video file beside the session one over its
bytes. A reader recomputes a digest from the rows on disk: a mismatch means bytes changed
after they were written (bit rot, a bad disk or copy), and the rows are refused, not read.

Why CRC-32 (docs/raw-session-format.md, *Integrity*): it is the fastest standard check here
(~1.6 GB/s, against ~0.7 GB/s for SHA-256 on the same machine), it continues over batches
with an integer state, and it detects every burst of up to 32 bits and all but 2^-32 of other
random damage; it does not resist forgery, which is not what it is for. HDF5's Fletcher32
filter is not used: partly filled chunks are rewritten at every flush, so a crash in the
middle of a rewrite would make a whole chunk (finished rows with it) fail its checksum.

Canonical bytes of a column (writer and checker alike): numbers as little-endian C-order
arrays of the stored dtype; text as, per value, its UTF-8 length (uint32 LE) then the bytes.
A compound dataset's digest is the CRC-32 of its fields' CRC-32s (uint32 LE, field order).
"""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from visemecap.errors import InputError

#: the algorithm names in /digests: rows of a dataset, an attribute set, a file's bytes
ROWS, ATTRS, FILE = "crc32", "crc32-attrs", "crc32-file"
_FILE_BLOCK = 1 << 20
_BULK_BYTES = 64 << 20  # read a dataset's checksummed rows at once up to this size


class DamagedDataError(InputError):
    """Stored rows a reader was about to read do not match their checksum (exit 3): bytes
    of the file changed after they were written."""


def column_crc(data, text: bool, crc: int = 0) -> int:
    """CRC-32 of one column's rows ``data`` (n, ...) continued from ``crc``."""
    if text:
        parts = []
        for v in data:
            b = v if isinstance(v, bytes) else str(v).encode("utf-8")
            parts += (len(b).to_bytes(4, "little"), b)
        return zlib.crc32(b"".join(parts), crc)
    a = np.asarray(data)
    a = np.ascontiguousarray(a, a.dtype.newbyteorder("<"))
    # the bytes as one flat buffer (a memoryview of an empty (0, k) array cannot be cast)
    return zlib.crc32(a.reshape(-1).view(np.uint8), crc)


def range_crcs(data, text: bool, edges, crc: int = 0) -> list[int]:
    """CRC-32 of each range ``data[edges[i]:edges[i + 1]]`` of one column's rows (n, ...),
    the first continued from ``crc``: what :func:`column_crc` gives each range, from one
    buffer of the column's canonical bytes (a range of a few rows costs one ``zlib.crc32``
    of a slice, not a conversion of its own)."""
    edges = np.asarray(edges, dtype=np.int64)
    if text:
        parts = [v if isinstance(v, bytes) else str(v).encode("utf-8") for v in data]
        blob = b"".join(p for b in parts for p in (len(b).to_bytes(4, "little"), b))
        at = np.concatenate([[0], np.cumsum([4 + len(b) for b in parts], dtype=np.int64)])
        at = at[edges]
    else:
        a = np.asarray(data)
        a = np.ascontiguousarray(a, a.dtype.newbyteorder("<"))
        blob = a.tobytes()
        at = edges * (a[:1].nbytes if len(a) else 0)
    view = memoryview(blob)
    out = [zlib.crc32(view[at[0] : at[1]], crc)] if len(at) > 1 else []
    out += [zlib.crc32(view[lo:hi]) for lo, hi in zip(at[1:-1].tolist(), at[2:].tolist())]
    return out


def combine(crcs) -> int:
    """One CRC-32 of several (a compound dataset's fields, in field order)."""
    return zlib.crc32(b"".join(int(c).to_bytes(4, "little") for c in crcs))


def hex_digest(crc: int) -> str:
    return f"{crc & 0xFFFFFFFF:08x}"


def _is_text(dtype) -> bool:
    return h5py.check_string_dtype(dtype) is not None


def array_crc(data: np.ndarray, dtype: np.dtype) -> int:
    """CRC-32 of rows read from a dataset of ``dtype`` (a compound one: of its fields')."""
    if dtype.names is None:
        return column_crc(data, _is_text(dtype))
    return combine(column_crc(data[n], _is_text(dtype.fields[n][0])) for n in dtype.names)


def rows_crc(ds: h5py.Dataset, start: int, stop: int) -> int:
    """CRC-32 of rows ``start:stop`` of a dataset as stored (a scalar dataset: its value)."""
    if ds.shape == ():
        return column_crc([ds[()]], _is_text(ds.dtype))
    return array_crc(ds[start:stop], ds.dtype)


def _plain(v):
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, list):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def attrs_crc(node) -> int:
    """CRC-32 of a group's or dataset's attributes (names and values as sorted JSON)."""
    text = json.dumps({k: _plain(node.attrs[k]) for k in sorted(node.attrs)}, sort_keys=True)
    return zlib.crc32(text.encode("utf-8"))


def file_crc(path: Path) -> tuple[int, int]:
    """(CRC-32, size in bytes) of a file's bytes."""
    crc = size = 0
    with open(path, "rb") as fh:
        while block := fh.read(_FILE_BLOCK):
            crc = zlib.crc32(block, crc)
            size += len(block)
    return crc, size


@dataclass(frozen=True)
class Digest:
    """One row of ``/digests``: ``take_id`` ("" = session level or a video file), HDF5
    ``dataset`` path (or a video file's path relative to the session's folder), rows
    ``start:stop`` (a file: bytes ``0:size``), ``algorithm`` and hex ``digest``."""

    dataset: str
    take_id: str
    start: int
    stop: int
    algorithm: str
    digest: str
    segment: int

    @property
    def rows(self) -> str:
        return (
            f"bytes 0-{self.stop}" if self.algorithm == FILE else f"rows {self.start}-{self.stop}"
        )


def check_digest(f: h5py.File, d: Digest, folder: Path) -> str | None:
    """None when the stored bytes match ``d``, else what is wrong (one phrase)."""
    try:
        if d.algorithm == FILE:
            p = folder / d.dataset
            if not p.is_file():
                return "the file is missing"
            crc, size = file_crc(p)
            if size != d.stop:
                return f"{size} bytes where {d.stop} were written"
        else:
            node = f.get(d.dataset)
            if node is None:
                return "the dataset is missing"
            if d.algorithm == ATTRS:
                crc = attrs_crc(node)
            elif d.algorithm == ROWS and isinstance(node, h5py.Dataset):
                n = 1 if node.shape == () else node.shape[0]
                if n < d.stop:
                    return f"only {n} rows stored"
                crc = rows_crc(node, d.start, d.stop)
            else:
                return f"unknown check {d.algorithm!r}"
    except (OSError, RuntimeError, ValueError, KeyError, TypeError) as exc:
        return f"unreadable ({' '.join(str(exc).split())[:120]})"
    return None if hex_digest(crc) == d.digest else "bytes differ from their checksum"


def check_many(f: h5py.File, digests, folder: Path) -> dict:
    """:func:`check_digest` of many digests, ``{digest: None or what is wrong}``: the rows of
    each dataset are read once when their span is small (a session's record tables hold
    thousands of one-row digests), else digest by digest (images)."""
    out, by_dataset = {}, {}
    for d in digests:
        if d.algorithm == ROWS:
            by_dataset.setdefault(d.dataset, []).append(d)
        else:
            out[d] = check_digest(f, d, folder)
    for path, group in by_dataset.items():
        node = f.get(path)
        bulk = None
        if isinstance(node, h5py.Dataset) and node.shape != () and len(group) > 1:
            lo = min(d.start for d in group)
            hi = min(max(d.stop for d in group), node.shape[0])
            row_bytes = node.dtype.itemsize * int(np.prod(node.shape[1:], dtype=np.int64))
            if (hi - lo) * row_bytes <= _BULK_BYTES:
                try:
                    bulk, dtype = node[lo:hi], node.dtype
                except (OSError, RuntimeError, ValueError):
                    bulk = None  # an unreadable chunk: digest by digest, to say which
        for d in group:
            if bulk is None or d.stop > hi:
                out[d] = check_digest(f, d, folder)
            else:
                crc = array_crc(bulk[d.start - lo : d.stop - lo], dtype)
                out[d] = None if hex_digest(crc) == d.digest else "bytes differ from their checksum"
    return out


@dataclass
class TakeCheck:
    """What ``rig inspect --verify`` found for one take: ``status`` "ok" (every digest
    matches), "damaged" (``damaged``: (dataset, rows, why) of each mismatch) or "unverified"
    (no digest: a take cut off by a crash, or a file from before digests); ``notes``: parts
    of an otherwise checked take that have no digest (e.g. a video file not yet finished)."""

    take_id: str
    take_status: str
    status: str = "unverified"
    checked: int = 0
    damaged: list = field(default_factory=list)
    notes: list = field(default_factory=list)


@dataclass
class VerifyReport:
    """Per take checks and the session-level ones (``session``: a TakeCheck with id "")."""

    has_table: bool
    takes: list
    session: TakeCheck

    @property
    def any_damaged(self) -> bool:
        return self.session.status == "damaged" or any(t.status == "damaged" for t in self.takes)

    def lines(self) -> list[str]:
        out = []
        if not self.has_table:
            out.append("no checksums in this file (written before they were kept): unverified")
        s = self.session
        out.append(f"session: {s.status} ({s.checked} checksums)")
        out += [f"  damaged: {ds} {rows}: {why}" for ds, rows, why in s.damaged]
        for t in self.takes:
            head = f"take {t.take_id} ({t.take_status}): {t.status}"
            if t.status != "unverified":
                head += f" ({t.checked} checksums)"
            elif t.take_status == "incomplete":
                head += " (cut off before its end: no checksum)"
            out.append(head)
            out += [f"  damaged: {ds} {rows}: {why}" for ds, rows, why in t.damaged]
            out += [f"  unverified: {n}" for n in t.notes]
        n = {k: sum(t.status == k for t in self.takes) for k in ("ok", "damaged", "unverified")}
        out.append(f"takes: {n['ok']} ok, {n['damaged']} damaged, {n['unverified']} unverified")
        return out

"""The raw session file: the rig's HDF5 recording of one session.

Written only by the rig (:class:`RawSessionWriter`); opened read-only by everything else
(:class:`RawSession`). Every group, dataset, attribute and unit is documented in
``docs/raw-session-format.md``; the short version:

- default HDF5 file format (no ``libver='latest'``, no SWMR: see the field notes, a crashed
  file in those modes needs ``h5clear`` which we never run);
- append-only tables (one 1-D or N-D extendable chunked dataset per column) buffered in
  memory and written in batches, flushed at every take start and end and at least once a
  second while data is appended, so after ``kill -9`` every finished take stays readable;
- one group per take; a take's end (``end_ns``, ``status``) is written as new attributes
  when it ends, never by rewriting what was there. A take without an end is ``incomplete``;
  a take named by a later take's ``supersedes`` is ``superseded`` (derived by the reader);
- every table row carries the ``segment`` it was written in (one segment per writer open:
  create or resume), because ``CLOCK_MONOTONIC`` restarts after a reboot and times of two
  segments may overlap.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from pathlib import Path

import h5py
import numpy as np
from h5py import h5s, h5t

from visemecap import __version__
from visemecap.errors import InputError

RAW_FORMAT = "visemecap.raw"
ANALYSIS_FORMAT = "visemecap.analysis"
FORMAT_VERSION = 1
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"

TAKE_STATUSES = ("complete", "aborted", "superseded", "incomplete")
TAKE_KINDS = ("vcv", "static", "word")
#: rows beyond the last flush may read as this fill value after a crash: the reader trims them
HOST_NS_FILL = np.iinfo(np.int64).min

_CHUNK_BYTES = 64 * 1024  # target chunk size: partly filled chunks are rewritten at every flush
_BATCH_ROWS = 256  # buffered rows per table before they are written to HDF5
_BATCH_BYTES = 8 * 1024 * 1024  # ... or this many buffered bytes (raw images)
_STR = h5py.string_dtype("utf-8")


# --------------------------------------------------------------------------------------------
# records
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SessionMetadata:
    """What a session is. ``speed_spm`` is syllables per minute (None when a plan mixes speeds);
    ``created_utc`` is ISO 8601 (filled in by the writer when empty)."""

    session_id: str
    speaker: str
    speed_spm: float | None
    rig_config_toml: str
    software_version: str
    simulated: bool
    created_utc: str = ""
    notes: str = ""


@dataclass(frozen=True)
class TakeStart:
    """The start of one take. ``start_ns`` is host ``CLOCK_MONOTONIC`` ns; ``supersedes`` names
    the earlier take this one redoes (that take is then reported ``superseded``)."""

    take_id: str
    prompt: str
    item: str
    repetition: int
    speed_spm: float
    kind: str
    sequence: tuple[str, ...]
    start_ns: int
    supersedes: str | None = None


@dataclass(frozen=True)
class TakeRecord:
    """One take as read back. ``status`` is the effective status (complete / aborted /
    superseded / incomplete); ``recorded_status`` what the rig wrote at the take's end (None
    when it never ended). ``end_ns`` is None for an incomplete take."""

    take_id: str
    prompt: str
    item: str
    repetition: int
    speed_spm: float
    kind: str
    sequence: tuple[str, ...]
    start_ns: int
    end_ns: int | None
    status: str
    recorded_status: str | None
    reason: str
    supersedes: str | None
    superseded_by: str | None
    segment: int
    order: int

    @property
    def duration_s(self) -> float | None:
        """Seconds from start to end, None for an incomplete take."""
        return None if self.end_ns is None else (self.end_ns - self.start_ns) * 1e-9


@dataclass(frozen=True)
class CameraInfo:
    """A camera as recorded. ``latency_ns``/``spread_ns``: the last LED sync check (None if
    none was stored); ``n_frames`` rows of 2D data, ``n_images`` stored raw frames."""

    name: str
    uri: str
    width: int
    height: int
    nominal_fps: float
    marker_names: tuple[str, ...]
    store_frames: bool
    n_frames: int
    n_images: int
    n_drops: int
    dropped_frames: int
    latency_ns: float | None
    spread_ns: float | None


class _Rows:
    """len() of a table record: the length of its first column."""

    def __len__(self) -> int:
        return len(getattr(self, fields(self)[0].name))


@dataclass
class FrameTable(_Rows):
    """Per-frame rows of one camera: ``index`` (n,) the source's own frame number, ``host_ns``
    (n,) exposure time, ``sequence`` (n,) driver sequence (-1 = none), ``flags`` (n,) uint32,
    ``markers2d`` (n, n_markers, 2) float32 px (OpenCV convention: pixel centres on integers,
    NaN = not seen), ``led`` (n,) float32 LED brightness, ``segment`` (n,) writer segment."""

    index: np.ndarray
    host_ns: np.ndarray
    sequence: np.ndarray
    flags: np.ndarray
    markers2d: np.ndarray
    led: np.ndarray
    segment: np.ndarray


@dataclass
class ImageTable:
    """Stored raw frames: ``index`` (n,), ``host_ns`` (n,), ``images`` (n, height, width) uint8."""

    index: np.ndarray
    host_ns: np.ndarray
    images: np.ndarray


@dataclass
class Beats(_Rows):
    """Metronome beats: ``index`` (n,) beat number from START, ``device_us`` (n,) uint32 raw
    device counter, ``device_us_unwrapped`` (n,) int64, ``host_ns`` (n,) mapped host time."""

    index: np.ndarray
    device_us: np.ndarray
    device_us_unwrapped: np.ndarray
    host_ns: np.ndarray
    segment: np.ndarray


@dataclass
class SyncSamples(_Rows):
    """Clock-sync round trips: host send/receive ns and the device's unwrapped µs reply."""

    host_send_ns: np.ndarray
    host_recv_ns: np.ndarray
    device_us_unwrapped: np.ndarray
    segment: np.ndarray


@dataclass
class Drops(_Rows):
    """Dropped-frame records of one camera: ``count`` frames lost after ``after_index``."""

    after_index: np.ndarray
    host_ns: np.ndarray
    count: np.ndarray
    reason: list[str]
    segment: np.ndarray


@dataclass
class Events(_Rows):
    """Session events (``kind`` e.g. metronome-unplugged, camera-stall, disk-low, resumed)."""

    host_ns: np.ndarray
    kind: list[str]
    message: list[str]
    segment: np.ndarray


@dataclass
class Segment:
    """One opening of the file by a writer (create or resume)."""

    segment: int
    mode: str
    opened_utc: str
    opened_host_ns: int
    boot_id: str
    software_version: str


# column layouts: name -> (dtype, shape of one row)
def _frame_columns(n_markers: int) -> dict:
    cols = {
        "index": (np.int64, ()),
        "host_ns": (np.int64, ()),
        "sequence": (np.int64, ()),
        "flags": (np.uint32, ()),
        "markers2d": (np.float32, (n_markers, 2)),
        "led": (np.float32, ()),
        "segment": (np.uint16, ()),
    }
    if n_markers == 0:
        # A camera that does not track (track = false) has no 2D column: HDF5 cannot chunk a
        # zero-length dimension. Readers give it an empty (n, 0, 2) array.
        del cols["markers2d"]
    return cols


def _image_columns(height: int, width: int) -> dict:
    return {
        "index": (np.int64, ()),
        "host_ns": (np.int64, ()),
        "image": (np.uint8, (height, width)),
        "segment": (np.uint16, ()),
    }


_DROP_COLUMNS = {
    "after_index": (np.int64, ()),
    "host_ns": (np.int64, ()),
    "count": (np.int64, ()),
    "reason": (_STR, ()),
    "segment": (np.uint16, ()),
}
_SYNC_CHECK_COLUMNS = {
    "host_ns": (np.int64, ()),
    "latency_ns": (np.float64, ()),
    "spread_ns": (np.float64, ()),
    "segment": (np.uint16, ()),
}
_BEAT_COLUMNS = {
    "index": (np.int64, ()),
    "device_us": (np.uint32, ()),
    "device_us_unwrapped": (np.int64, ()),
    "host_ns": (np.int64, ()),
    "segment": (np.uint16, ()),
}
_SYNC_COLUMNS = {
    "host_send_ns": (np.int64, ()),
    "host_recv_ns": (np.int64, ()),
    "device_us_unwrapped": (np.int64, ()),
    "segment": (np.uint16, ()),
}
_EVENT_COLUMNS = {
    "host_ns": (np.int64, ()),
    "kind": (_STR, ()),
    "message": (_STR, ()),
    "segment": (np.uint16, ()),
}
_TAKE_START_COLUMNS = {
    "take_id": (_STR, ()),
    "order": (np.int64, ()),
    "segment": (np.uint16, ()),
    "prompt": (_STR, ()),
    "item": (_STR, ()),
    "repetition": (np.int64, ()),
    "speed_spm": (np.float64, ()),
    "kind": (_STR, ()),
    "sequence": (_STR, ()),
    "start_ns": (np.int64, ()),
    "supersedes": (_STR, ()),
    "begun_utc": (_STR, ()),
}
_TAKE_END_COLUMNS = {
    "take_id": (_STR, ()),
    "end_ns": (np.int64, ()),
    "status": (_STR, ()),
    "reason": (_STR, ()),
    "ended_utc": (_STR, ()),
    "segment": (np.uint16, ()),
}
_SEGMENT_COLUMNS = {
    "mode": (_STR, ()),
    "segment": (np.uint16, ()),
    "opened_utc": (_STR, ()),
    "opened_host_ns": (np.int64, ()),
    "boot_id": (_STR, ()),
    "software_version": (_STR, ()),
}


# --------------------------------------------------------------------------------------------
# opening and checking files (shared with toolkit.analysis_file and the CLIs)
# --------------------------------------------------------------------------------------------
def open_visemecap_file(path, expected_format: str | None = None, mode: str = "r") -> h5py.File:
    """Open one of our HDF5 files, turning every way it can be wrong into an :class:`InputError`.

    Parameters
    ----------
    path : file to open.
    expected_format : ``"visemecap.raw"`` or ``"visemecap.analysis"``; None accepts either.
    mode : ``"r"`` or ``"r+"``.

    Raises
    ------
    InputError
        missing, not a file, not HDF5 (e.g. a text file), truncated or corrupt, locked by a
        writer (a live rig), HDF5 without our ``format`` attribute, the other format, or a
        newer ``format_version``.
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
        if fmt not in (RAW_FORMAT, ANALYSIS_FORMAT):
            raise InputError(
                f"{path}: an HDF5 file but not a visemecap file (root attribute "
                f"'format' is {fmt!r}, expected {RAW_FORMAT!r} or {ANALYSIS_FORMAT!r})"
            )
        if expected_format is not None and fmt != expected_format:
            what = (
                "an analysis file (open it with toolkit.analysis_file.AnalysisFile)"
                if fmt == ANALYSIS_FORMAT
                else "a raw session file (open it with rig.session_file.RawSession)"
            )
            raise InputError(f"{path}: this is {what}, expected {expected_format!r}")
        version = f.attrs.get("format_version")
        version = None if version is None else int(version)
        if version is None or version > FORMAT_VERSION or version < 1:
            raise InputError(
                f"{path}: {fmt} format_version {version} is not supported by "
                f"visemecap {__version__} (reads version {FORMAT_VERSION}); "
                f"upgrade visemecap"
            )
    except InputError:
        f.close()
        raise
    except Exception as exc:  # corrupt root object header or attributes
        f.close()
        raise InputError(
            f"{path}: corrupt HDF5 file (cannot read root attributes: {exc})"
        ) from None
    return f


def file_format(path) -> str:
    """``"visemecap.raw"`` or ``"visemecap.analysis"`` for a valid file, else InputError."""
    with open_visemecap_file(path) as f:
        return str(f.attrs["format"])


def _now_utc() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def _str(value) -> str:
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


def _check_name(kind: str, name: str) -> None:
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise ValueError(f"{kind} {name!r} is not a valid name (non-empty, no '/')")


# --------------------------------------------------------------------------------------------
# append-only tables
# --------------------------------------------------------------------------------------------
def _key(columns) -> str:
    return "host_ns" if "host_ns" in columns else next(iter(columns))


def _column(node, name: str, rows: slice) -> np.ndarray:
    """One column of a table: a field of a compound dataset or a dataset of a group."""
    if isinstance(node, h5py.Dataset):
        return node.fields(name)[rows] if node.shape[0] else np.zeros(0, node.dtype[name])
    return node[name][rows]


def _valid_rows(node, columns) -> int:
    """Rows a table holds. After a crash, columns of a column table may differ in length, and
    rows beyond the last flush may read as fill values (host_ns = HOST_NS_FILL in column
    tables, a zero/empty key in record tables): both are cut off."""
    if isinstance(node, h5py.Dataset):
        n = node.shape[0]
        bad = lambda v: v == b"" or v == "" or v == 0  # noqa: E731
    else:
        n = min(node[c].shape[0] for c in columns)
        bad = lambda v: v == HOST_NS_FILL  # noqa: E731
    key = _key(columns)
    while n:
        # a row written just before a crash may point at a string the file never received
        # (HDF5 keeps variable-length strings in a separate heap): such rows were not finished
        if not _row_readable(node, columns, n - 1):
            n -= 1
        elif key in columns and bad(_column(node, key, slice(n - 1, n))[0]):
            try:
                tail = _column(node, key, slice(max(0, n - 65536), n))
            except (OSError, RuntimeError):  # an unreadable row among the fill: row by row
                n -= 1
                continue
            good = np.flatnonzero([not bad(v) for v in tail])
            n = 0 if good.size == 0 else n - len(tail) + int(good[-1]) + 1
        else:
            break
    return n


def _row_readable(node, columns, i: int) -> bool:
    """Whether every column of row ``i`` reads back (False: a heap object lost in a crash)."""
    try:
        if isinstance(node, h5py.Dataset):
            node[i : i + 1]
        else:
            for c in columns:
                node[c][i : i + 1]
        return True
    except (OSError, RuntimeError):  # h5py raises either for a corrupt heap, by HDF5 version
        return False


def _read_table(node, columns: dict, rows: slice | None = None) -> dict:
    """Columns of a table as a dict name -> array (strings as a list of str)."""
    r = _TableReader(node, columns)
    return r.read(slice(0, r.n) if rows is None else rows)


class _TableReader:
    """Cached read access to one table of a file opened read-only (it cannot change while
    open: a writer would hold HDF5's lock), so 1,500 take lookups do not re-open datasets
    or re-read the time columns each time."""

    def __init__(self, node, columns: dict):
        self.node, self.columns = node, columns
        self.n = _valid_rows(node, columns)
        self.compound = isinstance(node, h5py.Dataset)
        self._ds = {} if self.compound else {c: node[c] for c in columns}
        self._time = None

    def read(self, rows: slice) -> dict:
        sl = slice(min(rows.start, self.n), min(rows.stop, self.n))
        if self.compound:
            data = self.node[sl] if sl.stop > sl.start else np.zeros(0, self.node.dtype)
            cols = {c: data[c] for c in self.columns}
        else:
            cols = {c: ds[sl] for c, ds in self._ds.items()}
        return {
            c: ([_str(v) for v in cols[c]] if d is _STR else cols[c])
            for c, (d, _inner) in self.columns.items()
        }

    def time_index(self) -> tuple:
        """(segment, host_ns, sorted within each segment, sorted overall)."""
        if self._time is None:
            seg = _column(self.node, "segment", slice(0, self.n))
            host = _column(self.node, "host_ns", slice(0, self.n))
            step = host[1:] >= host[:-1]
            self._time = (seg, host, bool(np.all(step[seg[1:] == seg[:-1]])), bool(np.all(step)))
        return self._time

    def window(self, start_ns, end_ns, segment) -> slice:
        """Rows with start_ns <= host_ns <= end_ns (None = unbounded), in ``segment``."""
        seg, host, sorted_in_segment, sorted_overall = self.time_index()
        lo, hi = 0, len(seg)
        if segment is not None:
            lo, hi = (
                int(np.searchsorted(seg, segment, "left")),
                int(np.searchsorted(seg, segment, "right")),
            )
        if start_ns is None and end_ns is None:
            return slice(lo, hi)
        h = host[lo:hi]
        if sorted_in_segment if segment is not None else sorted_overall:
            a = 0 if start_ns is None else int(np.searchsorted(h, start_ns, "left"))
            b = len(h) if end_ns is None else int(np.searchsorted(h, end_ns, "right"))
            return slice(lo + a, lo + b)
        # not sorted (should not happen within one segment): the smallest range of rows
        # holding every match, which keeps the result one contiguous read
        ok = np.ones(len(h), bool)
        if start_ns is not None:
            ok &= h >= start_ns
        if end_ns is not None:
            ok &= h <= end_ns
        idx = np.flatnonzero(ok)
        return slice(lo + int(idx[0]), lo + int(idx[-1]) + 1) if idx.size else slice(lo, lo)


class _TableWriter:
    """One append-only table, appended in memory batches.

    Two layouts: a *record table* (``compound=True``) is one 1-D compound dataset, one row
    per record: one HDF5 write per flush, for the small tables (takes, beats, events, ...),
    where per-column writes would cost ~5x more; a *column table* is a group with one
    extendable chunked dataset per column, for frames (cheap partial reads of one column,
    N-D rows such as markers2d and images). Buffered rows are written by :meth:`write_pending`
    (few large writes are ~3x faster than one resize+write per row, see the field notes).
    """

    def __init__(self, parent: h5py.Group, name: str, columns: dict, compound: bool = False):
        self.columns = columns
        self.compound = compound
        self.name = f"{parent.name.rstrip('/')}/{name}"
        if compound:
            dtype = np.dtype(
                [(c, d if d is _STR else np.dtype(d)) for c, (d, _i) in columns.items()]
            )
            if name not in parent:
                # a write into a chunk with variable-length strings costs time proportional to
                # the chunk (measured 65 us at 16 rows, 130 us at 512): small chunks for those
                has_str = any(d is _STR for d, _i in columns.values())
                rows = (
                    32 if has_str else int(np.clip(_CHUNK_BYTES // 4 // dtype.itemsize, 16, 4096))
                )
                parent.create_dataset(
                    name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(rows,)
                )
            node = parent[name]
            if not isinstance(node, h5py.Dataset) or set(node.dtype.names or ()) != set(columns):
                raise InputError(f"{parent.file.filename}: {self.name} is not the expected table")
            self._dtype = node.dtype
            self._ids = {None: node.id}
            self._mtypes = {None: h5t.py_create(self._dtype)}
        else:
            node = parent.require_group(name)
            for col, (dtype, inner) in columns.items():
                if col not in node:
                    row_bytes = max(
                        1,
                        int(np.prod(inner, dtype=np.int64))
                        * (16 if dtype is _STR else np.dtype(dtype).itemsize),
                    )
                    rows = int(np.clip(_CHUNK_BYTES // row_bytes, 1, 32768))
                    node.create_dataset(
                        col,
                        shape=(0, *inner),
                        maxshape=(None, *inner),
                        dtype=dtype,
                        chunks=(rows, *inner),
                        fillvalue=HOST_NS_FILL if col == "host_ns" else None,
                    )
                elif node[col].shape[1:] != tuple(inner):
                    raise InputError(
                        f"{parent.file.filename}: {self.name}/{col} has row shape "
                        f"{node[col].shape[1:]}, expected {tuple(inner)}"
                    )
            # low-level handles: h5py's high-level resize + slice assignment costs ~4x more
            self._ids = {col: node[col].id for col in columns}
            self._mtypes = {
                col: h5t.py_create(d if d is _STR else np.dtype(d))
                for col, (d, _i) in columns.items()
            }
        self.n_written = _valid_rows(node, columns)
        self._pending: list[dict] = []
        self._pending_rows = 0
        self._pending_bytes = 0

    @property
    def n_rows(self) -> int:
        """Rows in the table including those still buffered."""
        return self.n_written + self._pending_rows

    def append(self, rows: dict) -> None:
        n = None
        for name, (dtype, inner) in self.columns.items():
            col = rows[name]
            if dtype is _STR:
                col = np.asarray([col] if isinstance(col, str) else list(col), dtype=object)
            else:
                col = np.asarray(col, dtype=dtype)
            if col.ndim != 1 + len(inner) or col.shape[1:] != tuple(inner):
                raise ValueError(
                    f"{self.name}/{name}: array of shape {col.shape}, expected (n, *{tuple(inner)})"
                )
            if n is None:
                n = col.shape[0]
            elif col.shape[0] != n:
                raise ValueError(f"{self.name}: column {name} has {col.shape[0]} rows, others {n}")
            rows[name] = col
        if not n:
            return
        self._pending.append(rows)
        self._pending_rows += n
        self._pending_bytes += sum(c.nbytes for c in rows.values())
        if self._pending_rows >= _BATCH_ROWS or self._pending_bytes >= _BATCH_BYTES:
            self.write_pending()

    @staticmethod
    def _write(did, mtype, data: np.ndarray, start: int, stop: int) -> None:
        inner = data.shape[1:]
        did.set_extent((stop, *inner))
        fspace = did.get_space()
        fspace.select_hyperslab((start,) + (0,) * len(inner), (stop - start, *inner))
        did.write(h5s.create_simple(data.shape), fspace, data, mtype=mtype)

    def write_pending(self) -> None:
        if not self._pending_rows:
            return
        start, stop = self.n_written, self.n_written + self._pending_rows
        merged = {}
        for name, (dtype, _inner) in self.columns.items():
            parts = [p[name] for p in self._pending]
            data = parts[0] if len(parts) == 1 else np.concatenate(parts)
            merged[name] = data.astype(_STR) if dtype is _STR else data
        if self.compound:
            rec = np.empty(stop - start, dtype=self._dtype)
            for name, data in merged.items():
                rec[name] = data
            self._write(self._ids[None], self._mtypes[None], rec, start, stop)
        else:
            for name, data in merged.items():
                self._write(
                    self._ids[name], self._mtypes[name], np.ascontiguousarray(data), start, stop
                )
        self.n_written = stop
        self._pending.clear()
        self._pending_rows = 0
        self._pending_bytes = 0


def _segment_col(n: int, segment: int) -> np.ndarray:
    return np.full(n, segment, dtype=np.uint16)


# --------------------------------------------------------------------------------------------
# writer
# --------------------------------------------------------------------------------------------
class RawSessionWriter:
    """Writes one raw session file. Use from one thread; call :meth:`close` (or use ``with``).

    Create with :meth:`create` (new file) or :meth:`resume` (append new takes to an existing
    file that reads cleanly). Data is buffered and flushed to the file at every take start
    and end and at least every ``flush_interval_s`` while data is appended. ``fsync`` also
    forces it to the disk at each take end and at close (survives power loss, not only
    ``kill -9``); by default on for recorded sessions, off for simulated ones.
    """

    def __init__(
        self, f: h5py.File, mode: str, *, flush_interval_s: float = 1.0, fsync: bool | None = None
    ):
        self._f = f
        self.path = Path(f.filename)
        self.flush_interval_s = float(flush_interval_s)
        # simulated sessions can be regenerated: no fsync by default (1500 fsyncs cost seconds)
        self.fsync = (not bool(f.attrs["simulated"])) if fsync is None else bool(fsync)
        self._last_flush = time.monotonic()
        self._closed = False
        self._dirty = False
        f.require_group("cameras")
        takes = f.require_group("takes")
        self._starts = _TableWriter(takes, "started", _TAKE_START_COLUMNS, True)
        self._ends = _TableWriter(takes, "ended", _TAKE_END_COLUMNS, True)
        self._segments = _TableWriter(f, "segments", _SEGMENT_COLUMNS, True)
        self.segment = self._segments.n_rows
        self._beats = _TableWriter(f, "beats", _BEAT_COLUMNS, True)
        self._sync = _TableWriter(f, "sync_samples", _SYNC_COLUMNS, True)
        self._events = _TableWriter(f, "events", _EVENT_COLUMNS, True)
        self._cameras: dict[str, dict] = {}
        for name, g in f["cameras"].items():
            self._attach_camera(name, g)
        started = _read_table(takes["started"], _TAKE_START_COLUMNS)
        self._take_ids = set(started["take_id"])
        self._order = 1 + int(np.max(started["order"], initial=-1))
        self._open_take: str | None = None
        self._segments.append(
            {
                "segment": [self.segment],
                "mode": [mode],
                "opened_utc": [_now_utc()],
                "opened_host_ns": [time.monotonic_ns()],
                "boot_id": [_boot_id()],
                "software_version": [__version__],
            }
        )
        self.flush()

    # -- opening --------------------------------------------------------------------------
    @classmethod
    def create(cls, path, meta: SessionMetadata, **options) -> RawSessionWriter:
        """Create a new session file; refuses to overwrite an existing file (InputError)."""
        path = Path(path)
        if path.exists():
            raise InputError(
                f"{path}: already exists; the rig never overwrites a recording. "
                f"Choose another --out, or resume it"
            )
        try:
            f = h5py.File(path, "w-")  # default (earliest) file format on purpose, no SWMR
        except OSError as exc:
            raise InputError(f"{path}: cannot create session file: {exc}") from None
        f.attrs["format"] = RAW_FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["software_version"] = __version__
        f.attrs["session_id"] = meta.session_id
        f.attrs["speaker"] = meta.speaker
        f.attrs["speed_spm"] = np.nan if meta.speed_spm is None else float(meta.speed_spm)
        f.attrs["simulated"] = bool(meta.simulated)
        f.attrs["created_utc"] = meta.created_utc or _now_utc()
        f.attrs["notes"] = meta.notes
        f.attrs["metadata_software_version"] = meta.software_version
        # a TOML text can exceed the 64 kB attribute limit: keep it as a scalar string dataset
        f.create_dataset("rig_config_toml", data=meta.rig_config_toml, dtype=_STR)
        return cls(f, "create", **options)

    @classmethod
    def resume(cls, path, **options) -> RawSessionWriter:
        """Open an existing session to append new takes. The file must read cleanly with
        :class:`RawSession` first; existing takes and rows are never rewritten."""
        with RawSession.open(path) as s:
            incomplete = [t.take_id for t in s.takes if t.status == "incomplete"]
        try:
            f = h5py.File(path, "r+")
        except OSError as exc:
            raise InputError(f"{path}: cannot open for appending: {exc}") from None
        w = cls(f, "resume", **options)
        w.add_event(
            time.monotonic_ns(),
            "resumed",
            f"segment {w.segment}; incomplete takes left as they are: "
            f"{', '.join(incomplete) or 'none'}",
        )
        return w

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- cameras and frames -----------------------------------------------------------------
    def _attach_camera(self, name: str, g: h5py.Group) -> None:
        n_markers = len(g.attrs["marker_names"])
        cam = {
            "group": g,
            "n_markers": n_markers,
            "width": int(g.attrs["width"]),
            "height": int(g.attrs["height"]),
            "store_frames": bool(g.attrs["store_frames"]),
            "frames": _TableWriter(g, "frames", _frame_columns(n_markers)),
            "drops": _TableWriter(g, "drops", _DROP_COLUMNS, True),
            "sync_checks": _TableWriter(g, "sync_checks", _SYNC_CHECK_COLUMNS, True),
            "images": None,
        }
        if cam["store_frames"]:
            cam["images"] = _TableWriter(g, "images", _image_columns(cam["height"], cam["width"]))
        self._cameras[name] = cam

    def add_camera(
        self,
        name: str,
        uri: str,
        width: int,
        height: int,
        nominal_fps: float,
        marker_names: list[str],
        store_frames: bool,
    ) -> None:
        """Declare a camera (its frame size in px, nominal frame rate in Hz, the marker layout
        its 2D detections follow). On resume, re-adding an existing camera checks it matches."""
        _check_name("camera", name)
        marker_names = [str(m) for m in marker_names]
        if name in self._cameras:
            g = self._cameras[name]["group"]
            old = (
                int(g.attrs["width"]),
                int(g.attrs["height"]),
                [_str(m) for m in g.attrs["marker_names"]],
                bool(g.attrs["store_frames"]),
            )
            if old != (int(width), int(height), marker_names, bool(store_frames)):
                raise InputError(
                    f"{self.path}: camera {name!r} was recorded as {old[0]}x{old[1]} "
                    f"with {len(old[2])} markers, store_frames={old[3]}; it cannot "
                    f"change within a session (start a new session instead)"
                )
            return
        g = self._f["cameras"].create_group(name)
        g.attrs["uri"] = uri
        g.attrs["width"] = int(width)
        g.attrs["height"] = int(height)
        g.attrs["nominal_fps"] = float(nominal_fps)
        g.attrs["marker_names"] = np.array(marker_names, dtype=_STR)
        g.attrs["store_frames"] = bool(store_frames)
        self._attach_camera(name, g)
        self.flush()

    def _camera(self, name: str) -> dict:
        try:
            return self._cameras[name]
        except KeyError:
            raise ValueError(
                f"camera {name!r} was not added (add_camera first); known: {sorted(self._cameras)}"
            ) from None

    def append_frames(
        self, camera: str, index, host_ns, sequence, flags, markers2d, led, images=None
    ) -> None:
        """Append n frames of one camera.

        Parameters
        ----------
        index : (n,) int64, the source's own frame number.
        host_ns : (n,) int64, host CLOCK_MONOTONIC ns of each exposure.
        sequence : (n,) int64 driver sequence number, -1 where the source has none.
        flags : (n,) uint32 FrameFlags bitmask.
        markers2d : (n, n_markers, 2) float32 px, OpenCV convention, NaN = not seen.
        led : (n,) float32 metronome-LED brightness.
        images : (n, height, width) uint8 or None; only for a camera added with store_frames.
        """
        cam = self._camera(camera)
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        n = len(index)
        row = {
            "index": index,
            "host_ns": host_ns,
            "sequence": sequence,
            "flags": flags,
            "led": led,
            "segment": _segment_col(n, self.segment),
        }
        if cam["n_markers"]:
            row["markers2d"] = np.asarray(markers2d, dtype=np.float32).reshape(
                n, cam["n_markers"], 2
            )
        cam["frames"].append(row)
        if images is not None:
            self.append_images(camera, index, host_ns, images)
        self._flush_if_due()

    def append_images(self, camera: str, index, host_ns, images) -> None:
        """Store raw frames (n, height, width) uint8 uncompressed, e.g. every Nth frame."""
        cam = self._camera(camera)
        if cam["images"] is None:
            raise ValueError(f"camera {camera!r} was added with store_frames=False")
        images = np.asarray(images)
        if images.dtype != np.uint8:
            raise ValueError(f"images must be uint8, got {images.dtype}")
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        cam["images"].append(
            {
                "index": index,
                "host_ns": host_ns,
                "image": images,
                "segment": _segment_col(len(index), self.segment),
            }
        )
        self._flush_if_due()

    def add_drop(
        self, camera: str, after_index: int, host_ns: int, count: int, reason: str
    ) -> None:
        """Record that ``count`` frames were lost after frame ``after_index`` (host_ns: when
        the loss was noticed). Never drop a frame silently."""
        self._camera(camera)["drops"].append(
            {
                "after_index": [after_index],
                "host_ns": [host_ns],
                "count": [count],
                "reason": [reason],
                "segment": [self.segment],
            }
        )
        self._flush_if_due()

    def set_sync_offsets(self, camera: str, latency_ns: float, spread_ns: float) -> None:
        """Store an LED sync check of a camera: latency of its exposure time stamps relative to
        the metronome's beats and the spread of that latency (ns). The last one counts."""
        self._camera(camera)["sync_checks"].append(
            {
                "host_ns": [time.monotonic_ns()],
                "latency_ns": [latency_ns],
                "spread_ns": [spread_ns],
                "segment": [self.segment],
            }
        )
        self._flush_if_due()

    # -- metronome and events ---------------------------------------------------------------
    def append_beats(self, index, device_us, device_us_unwrapped, host_ns) -> None:
        """Append beats: number (n,), raw device µs (n,) uint32, unwrapped µs (n,) int64,
        mapped host ns (n,) int64."""
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        self._beats.append(
            {
                "index": index,
                "device_us": device_us,
                "device_us_unwrapped": device_us_unwrapped,
                "host_ns": host_ns,
                "segment": _segment_col(len(index), self.segment),
            }
        )
        self._flush_if_due()

    def append_sync_samples(self, host_send_ns, host_recv_ns, device_us_unwrapped) -> None:
        """Append TIME round trips (n,) each, so the clock map can be recomputed offline."""
        host_send_ns = np.asarray(host_send_ns, dtype=np.int64).reshape(-1)
        self._sync.append(
            {
                "host_send_ns": host_send_ns,
                "host_recv_ns": host_recv_ns,
                "device_us_unwrapped": device_us_unwrapped,
                "segment": _segment_col(len(host_send_ns), self.segment),
            }
        )
        self._flush_if_due()

    def add_event(self, host_ns: int, kind: str, message: str) -> None:
        """Record a session event (e.g. metronome-unplugged, camera-stall, disk-low)."""
        self._events.append(
            {"host_ns": [host_ns], "kind": [kind], "message": [message], "segment": [self.segment]}
        )
        self._flush_if_due()

    # -- takes --------------------------------------------------------------------------------
    def begin_take(self, take: TakeStart) -> None:
        """Start a take (one group under /takes). Flushes, so a crash reports it incomplete."""
        _check_name("take_id", take.take_id)
        if self._open_take is not None:
            raise ValueError(
                f"take {self._open_take!r} is still open; end it before beginning {take.take_id!r}"
            )
        if take.take_id in self._take_ids:
            raise ValueError(
                f"take {take.take_id!r} already exists in {self.path}; a redo is a "
                f"new take id with supersedes={take.take_id!r}"
            )
        if take.supersedes is not None and take.supersedes not in self._take_ids:
            raise ValueError(f"take {take.take_id!r} supersedes unknown take {take.supersedes!r}")
        if take.kind not in TAKE_KINDS:
            raise ValueError(f"take kind {take.kind!r} not one of {TAKE_KINDS}")
        if any(" " in s or not s for s in take.sequence):
            raise ValueError(
                f"sequence {take.sequence!r}: viseme names must be non-empty without spaces"
            )
        self._starts.append(
            {
                "take_id": [take.take_id],
                "order": [self._order],
                "segment": [self.segment],
                "prompt": [take.prompt],
                "item": [take.item],
                "repetition": [int(take.repetition)],
                "speed_spm": [float(take.speed_spm)],
                "kind": [take.kind],
                "sequence": [" ".join(take.sequence)],
                "start_ns": [int(take.start_ns)],
                "supersedes": [take.supersedes or ""],
                "begun_utc": [_now_utc()],
            }
        )
        self._order += 1
        self._take_ids.add(take.take_id)
        self._open_take = take.take_id
        self.flush()

    def end_take(self, take_id: str, status: str, end_ns: int, reason: str = "") -> None:
        """End the open take as 'complete' or 'aborted' (with a reason). Writes all buffered
        data first, then the end attributes, and flushes (and fsyncs if enabled)."""
        if status not in ("complete", "aborted"):
            raise ValueError(f"end status must be 'complete' or 'aborted', got {status!r}")
        if take_id != self._open_take:
            raise ValueError(f"take {take_id!r} is not the open take ({self._open_take!r})")
        # data before the end marker: the end is only on disk once the take's data is
        if self._dirty:
            self.flush()
        self._ends.append(
            {
                "take_id": [take_id],
                "end_ns": [int(end_ns)],
                "status": [status],
                "reason": [reason],
                "ended_utc": [_now_utc()],
                "segment": [self.segment],
            }
        )
        self._open_take = None
        self.flush()
        if self.fsync:
            os.fsync(self._f.id.get_vfd_handle())

    @property
    def open_take(self) -> str | None:
        """Id of the take begun and not yet ended."""
        return self._open_take

    # -- flushing -----------------------------------------------------------------------------
    def _tables(self):
        yield from (self._segments, self._beats, self._sync, self._events, self._starts, self._ends)
        for cam in self._cameras.values():
            yield from (
                t for k in ("frames", "images", "drops", "sync_checks") if (t := cam[k]) is not None
            )

    def flush(self) -> None:
        """Write every buffered row and flush HDF5's caches to the OS (not an fsync)."""
        for t in self._tables():
            t.write_pending()
        self._f.flush()
        self._last_flush = time.monotonic()
        self._dirty = False

    def _flush_if_due(self) -> None:
        self._dirty = True
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush_if_due(self) -> None:
        """Flush if the last flush is older than ``flush_interval_s`` (call from idle loops)."""
        self._flush_if_due()

    def close(self) -> None:
        """Flush and close. An open take stays without an end (reported incomplete): end it
        first (the rig ends it as aborted on SIGINT/SIGTERM)."""
        if self._closed:
            return
        self.flush()
        if self.fsync:
            os.fsync(self._f.id.get_vfd_handle())
        self._f.close()
        self._closed = True


# --------------------------------------------------------------------------------------------
# reader
# --------------------------------------------------------------------------------------------
class RawSession:
    """A raw session file opened read-only. Use :meth:`open`; close with :meth:`close` or ``with``.

    Attributes
    ----------
    path, metadata (SessionMetadata), format_version, software_version (of the writer),
    cameras (dict name -> CameraInfo), takes (list[TakeRecord] in recording order, with
    effective status).
    """

    def __init__(self, f: h5py.File):
        self._f = f
        self.path = Path(f.filename)
        try:
            self._load()
        except InputError:
            f.close()
            raise
        except (KeyError, OSError, ValueError, TypeError) as exc:
            f.close()
            raise InputError(
                f"{self.path}: damaged raw session file ({type(exc).__name__}: "
                f"{exc}); a file written by another program or corrupted"
            ) from None

    @classmethod
    def open(cls, path) -> RawSession:
        """Open a raw session read-only; InputError on a missing / truncated / corrupt /
        foreign file or one being written by a live rig."""
        return cls(open_visemecap_file(path, RAW_FORMAT, "r"))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        self._f.close()

    # -- loading --------------------------------------------------------------------------
    def _load(self) -> None:
        a = self._f.attrs
        speed = float(a["speed_spm"])
        self.format_version = int(a["format_version"])
        self.software_version = _str(a["software_version"])
        self.metadata = SessionMetadata(
            session_id=_str(a["session_id"]),
            speaker=_str(a["speaker"]),
            speed_spm=None if np.isnan(speed) else speed,
            rig_config_toml=_str(self._f["rig_config_toml"][()]),
            software_version=_str(a.get("metadata_software_version", self.software_version)),
            simulated=bool(a["simulated"]),
            created_utc=_str(a["created_utc"]),
            notes=_str(a.get("notes", "")),
        )
        self.cameras = {name: self._camera_info(name, g) for name, g in self._f["cameras"].items()}
        self.takes = self._load_takes()
        self._by_id = {t.take_id: t for t in self.takes}
        self._readers: dict[str, _TableReader] = {}

    def _camera_info(self, name: str, g: h5py.Group) -> CameraInfo:
        n_markers = len(g.attrs["marker_names"])
        frames = _valid_rows(g["frames"], _frame_columns(n_markers))
        images = (
            _valid_rows(g["images"], ("index", "host_ns", "image", "segment"))
            if "images" in g
            else 0
        )
        drops = _read_table(g["drops"], _DROP_COLUMNS)
        checks = _read_table(g["sync_checks"], _SYNC_CHECK_COLUMNS)
        return CameraInfo(
            name=name,
            uri=_str(g.attrs["uri"]),
            width=int(g.attrs["width"]),
            height=int(g.attrs["height"]),
            nominal_fps=float(g.attrs["nominal_fps"]),
            marker_names=tuple(_str(m) for m in g.attrs["marker_names"]),
            store_frames=bool(g.attrs["store_frames"]),
            n_frames=frames,
            n_images=images,
            n_drops=len(drops["count"]),
            dropped_frames=int(np.sum(drops["count"])),
            latency_ns=float(checks["latency_ns"][-1]) if len(checks["latency_ns"]) else None,
            spread_ns=float(checks["spread_ns"][-1]) if len(checks["spread_ns"]) else None,
        )

    def _load_takes(self) -> list[TakeRecord]:
        g = self._f["takes"]
        starts = _read_table(g["started"], _TAKE_START_COLUMNS)
        ends = _read_table(g["ended"], _TAKE_END_COLUMNS)
        end_of = {tid: i for i, tid in enumerate(ends["take_id"])}
        superseded_by: dict[str, str] = {}
        for tid, sup in zip(starts["take_id"], starts["supersedes"]):
            if sup:
                superseded_by.setdefault(sup, tid)
        takes = []
        for i in np.argsort(starts["order"], kind="stable"):
            take_id = starts["take_id"][i]
            e = end_of.get(take_id)
            recorded = None if e is None else ends["status"][e]
            if recorded is None:
                status = "incomplete"
            elif take_id in superseded_by:
                status = "superseded"
            else:
                status = recorded
            seq = starts["sequence"][i]
            takes.append(
                TakeRecord(
                    take_id=take_id,
                    prompt=starts["prompt"][i],
                    item=starts["item"][i],
                    repetition=int(starts["repetition"][i]),
                    speed_spm=float(starts["speed_spm"][i]),
                    kind=starts["kind"][i],
                    sequence=tuple(seq.split()) if seq else (),
                    start_ns=int(starts["start_ns"][i]),
                    end_ns=None if e is None else int(ends["end_ns"][e]),
                    status=status,
                    recorded_status=recorded,
                    reason="" if e is None else ends["reason"][e],
                    supersedes=starts["supersedes"][i] or None,
                    superseded_by=superseded_by.get(take_id),
                    segment=int(starts["segment"][i]),
                    order=int(starts["order"][i]),
                )
            )
        return takes

    # -- takes ----------------------------------------------------------------------------
    def take(self, take_id: str) -> TakeRecord:
        """The take with this id (KeyError-free: InputError naming the known ids' count)."""
        try:
            return self._by_id[take_id]
        except KeyError:
            raise InputError(
                f"{self.path}: no take {take_id!r} ({len(self.takes)} takes in the session)"
            ) from None

    def take_window(self, take_id: str) -> tuple[int, int | None, int]:
        """(start_ns, end_ns, segment) delimiting a take's data. For an incomplete take the
        window ends where the next take of its segment starts (None: end of the data)."""
        t = self.take(take_id)
        end = t.end_ns
        if end is None:
            later = [u.start_ns for u in self.takes if u.segment == t.segment and u.order > t.order]
            end = min(later) - 1 if later else None
        return t.start_ns, end, t.segment

    def take_frames(self, take_id: str, camera: str) -> FrameTable:
        """Frames of ``camera`` with start_ns <= host_ns <= end_ns of the take, in its segment."""
        start, end, segment = self.take_window(take_id)
        return self.frames(camera, start, end, segment=segment)

    def take_beats(self, take_id: str) -> Beats:
        """Beats whose mapped host time lies in the take's window."""
        start, end, segment = self.take_window(take_id)
        return self.beats(start, end, segment=segment)

    # -- tables -----------------------------------------------------------------------------
    def _reader(self, node, columns: dict) -> _TableReader:
        r = self._readers.get(node.name)
        if r is None:
            r = self._readers[node.name] = _TableReader(node, columns)
        return r

    def _cam_group(self, camera: str) -> h5py.Group:
        if camera not in self.cameras:
            raise InputError(
                f"{self.path}: no camera {camera!r} (cameras: {', '.join(self.cameras) or 'none'})"
            )
        return self._f["cameras"][camera]

    def frames(
        self,
        camera: str,
        start_ns: int | None = None,
        end_ns: int | None = None,
        segment: int | None = None,
    ) -> FrameTable:
        """Frames of one camera with start_ns <= host_ns <= end_ns (None = unbounded),
        optionally only those written in writer ``segment``."""
        r = self._frames_reader(camera)
        data = r.read(r.window(start_ns, end_ns, segment))
        data.setdefault("markers2d", np.zeros((len(data["index"]), 0, 2), np.float32))
        return FrameTable(**data)

    def _frames_reader(self, camera: str) -> _TableReader:
        r = self._readers.get(f"/cameras/{camera}/frames")
        if r is None:
            r = self._reader(
                self._cam_group(camera)["frames"],
                _frame_columns(len(self.cameras[camera].marker_names)),
            )
        return r

    def frame_times(self, camera: str) -> tuple[np.ndarray, np.ndarray]:
        """(host_ns (n,), segment (n,)) of every frame of a camera, without the 2D data."""
        seg, host, _sorted_in_segment, _sorted = self._frames_reader(camera).time_index()
        return host, seg

    def images(self, camera: str, frame_slice: slice = slice(None)) -> ImageTable:
        """Stored raw frames of a camera, rows ``frame_slice`` of its image table (which are
        the frame rows when every frame was stored)."""
        info = self.cameras.get(camera)
        g = self._cam_group(camera)
        if not info.store_frames or "images" not in g:
            raise InputError(
                f"{self.path}: camera {camera!r} was recorded without raw frames "
                f"(store_frames off); only 2D marker tracks are available"
            )
        g = g["images"]
        cols = _image_columns(info.height, info.width)
        start, stop, step = frame_slice.indices(info.n_images)
        if step != 1:
            raise ValueError("images(): frame_slice step must be 1")
        d = _read_table(g, cols, slice(start, stop))
        return ImageTable(index=d["index"], host_ns=d["host_ns"], images=d["image"])

    def drops(self, camera: str) -> Drops:
        """Dropped-frame records of a camera."""
        return Drops(**_read_table(self._cam_group(camera)["drops"], _DROP_COLUMNS))

    def sync_checks(self, camera: str) -> dict:
        """All LED sync checks of a camera: host_ns, latency_ns, spread_ns, segment arrays."""
        return _read_table(self._cam_group(camera)["sync_checks"], _SYNC_CHECK_COLUMNS)

    def beats(
        self, start_ns: int | None = None, end_ns: int | None = None, segment: int | None = None
    ) -> Beats:
        """Metronome beats (optionally with start_ns <= host_ns <= end_ns, in ``segment``)."""
        r = self._reader(self._f["beats"], _BEAT_COLUMNS)
        return Beats(**r.read(r.window(start_ns, end_ns, segment)))

    def sync_samples(self) -> SyncSamples:
        """All clock-sync round trips."""
        return SyncSamples(**_read_table(self._f["sync_samples"], _SYNC_COLUMNS))

    def events(self) -> Events:
        """All session events."""
        return Events(**_read_table(self._f["events"], _EVENT_COLUMNS))

    def segments(self) -> list[Segment]:
        """Every opening of the file by a writer, in order."""
        d = _read_table(self._f["segments"], _SEGMENT_COLUMNS)
        return [
            Segment(
                int(d["segment"][i]),
                d["mode"][i],
                d["opened_utc"][i],
                int(d["opened_host_ns"][i]),
                d["boot_id"][i],
                d["software_version"][i],
            )
            for i in range(len(d["segment"]))
        ]

    def status_counts(self) -> dict[str, int]:
        """Number of takes per effective status (every status present, zeros included)."""
        counts = dict.fromkeys(TAKE_STATUSES, 0)
        for t in self.takes:
            counts[t.status] += 1
        return counts

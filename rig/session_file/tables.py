"""The crash-tolerant append-only table engine under the raw session file.

A *table* is a set of equally long columns, appended to and never rewritten. Two layouts:

- a *record table* is one 1-D compound HDF5 dataset, one row per record (takes, beats,
  events, ...): one HDF5 write per flush;
- a *column table* is a group with one extendable chunked dataset per column (frames,
  images): cheap reads of one column, N-D rows such as ``markers2d`` and images.

A column layout is a dict ``name -> (dtype, shape of one row)`` (``STR`` for variable-length
UTF-8 text). :class:`TableWriter` buffers appended rows in memory and writes them in batches;
:func:`valid_rows` finds how many rows a table really holds after a crash (columns of unequal
length, fill values or lost heap strings past the last flush); :class:`TableReader` reads
rows and time windows of a table in a file opened read-only.
"""

from __future__ import annotations

import h5py
import numpy as np
from h5py import h5s, h5t

from visemecap.errors import InputError

from .digests import column_crc, combine, hex_digest, range_crcs

#: rows beyond the last flush may read as this fill value after a crash: the reader trims them
HOST_NS_FILL = np.iinfo(np.int64).min
#: dtype of variable-length UTF-8 text columns
STR = h5py.string_dtype("utf-8")

_CHUNK_BYTES = 64 * 1024  # target chunk size: partly filled chunks are rewritten at every flush
_BATCH_ROWS = 256  # buffered rows per table before they are written to HDF5
_BATCH_BYTES = 8 * 1024 * 1024  # ... or this many buffered bytes (raw images)


def as_str(value) -> str:
    """An HDF5 string value (bytes or str) as str."""
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


def _key(columns) -> str:
    return "host_ns" if "host_ns" in columns else next(iter(columns))


def _column(node, name: str, rows: slice) -> np.ndarray:
    """One column of a table: a field of a compound dataset or a dataset of a group."""
    if isinstance(node, h5py.Dataset):
        return node.fields(name)[rows] if node.shape[0] else np.zeros(0, node.dtype[name])
    return node[name][rows]


def valid_rows(node, columns) -> int:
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


def read_table(node, columns: dict, rows: slice | None = None) -> dict:
    """Columns of a table as a dict name -> array (strings as a list of str)."""
    r = TableReader(node, columns)
    return r.read(slice(0, r.n) if rows is None else rows)


class TableReader:
    """Cached read access to one table of a file opened read-only (it cannot change while
    open: a writer would hold HDF5's lock), so 1,500 take lookups do not re-open datasets
    or re-read the time columns each time."""

    def __init__(self, node, columns: dict):
        self.node, self.columns = node, columns
        self.n = valid_rows(node, columns)
        self.compound = isinstance(node, h5py.Dataset)
        self._ds = {} if self.compound else {c: node[c] for c in columns}
        self._time = None

    def read(self, rows: slice | np.ndarray) -> dict:
        """Columns of ``rows`` (a slice, or increasing row numbers as :meth:`window` gives
        them) as a dict name -> array (strings as a list of str)."""
        pick = None
        if isinstance(rows, slice):
            sl = slice(min(rows.start, self.n), min(rows.stop, self.n))
        else:  # one contiguous read of the rows' span, then the rows themselves
            pick = np.asarray(rows, np.int64)
            pick = pick[pick < self.n]
            sl = slice(int(pick[0]), int(pick[-1]) + 1) if pick.size else slice(0, 0)
            pick = pick - sl.start
        if self.compound:
            data = self.node[sl] if sl.stop > sl.start else np.zeros(0, self.node.dtype)
            cols = {c: data[c] for c in self.columns}
        else:
            cols = {c: ds[sl] for c, ds in self._ds.items()}
        if pick is not None:
            cols = {c: v[pick] for c, v in cols.items()}
        return {
            c: ([as_str(v) for v in cols[c]] if d is STR else cols[c])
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

    def window(self, start_ns, end_ns, segment) -> slice | np.ndarray:
        """Rows with start_ns <= host_ns <= end_ns (None = unbounded), in ``segment`` (None =
        every segment): a slice when they are contiguous, else their increasing row numbers.

        Rows are sorted by time within a segment, but not across segments: the host clock
        restarts after a reboot, so a later segment's times may repeat an earlier one's."""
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
        ok = np.ones(len(h), bool)
        if start_ns is not None:
            ok &= h >= start_ns
        if end_ns is not None:
            ok &= h <= end_ns
        return lo + np.flatnonzero(ok)


class TableWriter:
    """One append-only table, appended in memory batches.

    Two layouts: a *record table* (``compound=True``) is one 1-D compound dataset, one row
    per record: one HDF5 write per flush, for the small tables (takes, beats, events, ...),
    where per-column writes would cost ~5x more; a *column table* is a group with one
    extendable chunked dataset per column, for frames (cheap partial reads of one column,
    N-D rows such as markers2d and images). Buffered rows are written by :meth:`write_pending`
    (few large writes are ~3x faster than one resize+write per row).
    """

    def __init__(self, parent: h5py.Group, name: str, columns: dict, compound: bool = False):
        self.columns = columns
        self.compound = compound
        self.name = f"{parent.name.rstrip('/')}/{name}"
        if compound:
            dtype = np.dtype(
                [(c, d if d is STR else np.dtype(d)) for c, (d, _i) in columns.items()]
            )
            if name not in parent:
                # a write into a chunk with variable-length strings costs time proportional to
                # the chunk (measured 65 us at 16 rows, 130 us at 512): small chunks for those
                has_str = any(d is STR for d, _i in columns.values())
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
                        * (16 if dtype is STR else np.dtype(dtype).itemsize),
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
                col: h5t.py_create(d if d is STR else np.dtype(d))
                for col, (d, _i) in columns.items()
            }
        self.n_written = valid_rows(node, columns)
        # running CRC-32 of each column's rows since the last mark (rig.session_file.digests)
        self._mark = self.n_written
        self._crc = dict.fromkeys(columns, 0)
        self._pending: list[dict] = []
        self._pending_rows = 0
        self._pending_bytes = 0

    @property
    def n_rows(self) -> int:
        """Rows in the table including those still buffered."""
        return self.n_written + self._pending_rows

    def append(self, rows: dict) -> None:
        rows, n = self._checked(rows)
        if not n:
            return
        self._pending.append(rows)
        self._pending_rows += n
        self._pending_bytes += sum(c.nbytes for c in rows.values())
        if self._pending_rows >= _BATCH_ROWS or self._pending_bytes >= _BATCH_BYTES:
            self.write_pending()

    def _checked(self, rows: dict) -> tuple[dict, int]:
        """``rows`` as arrays of the columns' dtypes and row shapes, and how many rows they
        are (ValueError naming a column of another shape or length)."""
        n = None
        for name, (dtype, inner) in self.columns.items():
            col = rows[name]
            if dtype is STR:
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
        return rows, n or 0

    @staticmethod
    def _write(did, mtype, data: np.ndarray, start: int, stop: int) -> None:
        inner = data.shape[1:]
        did.set_extent((stop, *inner))
        fspace = did.get_space()
        fspace.select_hyperslab((start,) + (0,) * len(inner), (stop - start, *inner))
        did.write(h5s.create_simple(data.shape), fspace, data, mtype=mtype)

    def take_digests(self) -> list[tuple[str, int, int, str]]:
        """(dataset path, start row, stop row, hex CRC-32) of the rows written since the
        last call (or the opening), one per dataset (a record table is one dataset), and
        start again from here. Empty when no row was written."""
        start, stop = self._mark, self.n_written
        if stop == start:
            return []
        if self.compound:
            crc = combine(self._crc[n] for n in self._dtype.names)  # the stored field order
            out = [(self.name, start, stop, hex_digest(crc))]
        else:
            out = [(f"{self.name}/{c}", start, stop, hex_digest(v)) for c, v in self._crc.items()]
        self._mark = stop
        self._crc = dict.fromkeys(self.columns, 0)
        return out

    def discard_pending(self) -> None:
        """Forget the buffered rows (after the file failed: they cannot be written)."""
        self._pending.clear()
        self._pending_rows = 0
        self._pending_bytes = 0

    def _is_text(self, name: str) -> bool:
        if self.compound:
            return h5py.check_string_dtype(self._dtype[name]) is not None
        return self.columns[name][0] is STR

    def _stored(self, merged: dict, n: int) -> tuple[dict, dict]:
        """The arrays to write (``{None: record array}`` or one per column) and each column's
        rows as stored, which its CRC-32 is taken over."""
        if self.compound:
            rec = np.empty(n, dtype=self._dtype)
            for name, data in merged.items():
                rec[name] = data
            return {None: rec}, {name: rec[name] for name in merged}
        cols = {name: np.ascontiguousarray(data) for name, data in merged.items()}
        return cols, cols

    def _merged(self, parts: list[dict]) -> dict:
        merged = {}
        for name, (dtype, _inner) in self.columns.items():
            cols = [p[name] for p in parts]
            data = cols[0] if len(cols) == 1 else np.concatenate(cols)
            merged[name] = data.astype(STR) if dtype is STR else data
        return merged

    def write_pending(self) -> None:
        if not self._pending_rows:
            return
        start, stop = self.n_written, self.n_written + self._pending_rows
        arrays, stored = self._stored(self._merged(self._pending), stop - start)
        for name, data in stored.items():
            self._crc[name] = column_crc(data, self._is_text(name), self._crc[name])
        for key, data in arrays.items():
            self._write(self._ids[key], self._mtypes[key], data, start, stop)
        self.n_written = stop
        self._pending.clear()
        self._pending_rows = 0
        self._pending_bytes = 0

    def append_marked(self, rows: dict | None, marks) -> list[list[tuple[str, int, int, str]]]:
        """Write ``rows`` (None: none) at once after the buffered ones, and return for each of
        ``marks`` what :meth:`take_digests` would have returned if called when the table held
        that many rows: the digests of the rows from the previous mark (the last
        :meth:`take_digests`, then ``marks[i - 1]``) to ``marks[i]``. The mark moves to
        ``marks[-1]``; rows after it count towards the next digest.

        For a writer that has its takes whole: every take's digests come from memory in one
        pass over the rows, and the table gets one HDF5 write instead of one per take.
        ``marks`` (row counts) must not decrease and lie within the rows this call ends with
        and the rows written before it (ValueError otherwise)."""
        self.write_pending()
        start = self.n_written
        rows, n = self._checked(rows) if rows is not None else ({}, 0)
        stop = start + n
        marks = [int(m) for m in marks]
        if any(not start <= m <= stop for m in marks) or marks != sorted(marks):
            raise ValueError(
                f"{self.name}: marks must increase within rows {start} to {stop}, got "
                f"{marks[:3]}{'...' if len(marks) > 3 else ''}"
            )
        arrays = {}
        if n:
            arrays, stored = self._stored(self._merged([rows]), n)
            edges = [0, *(m - start for m in marks), n]
            crcs = {
                name: range_crcs(data, self._is_text(name), edges, self._crc[name])
                for name, data in stored.items()
            }
        else:  # nothing new: the first range is the rows written since the last mark
            crcs = {name: [crc] + [0] * len(marks) for name, crc in self._crc.items()}
        out = []
        for i, (lo, hi) in enumerate(zip([self._mark, *marks], marks)):
            if hi == lo:
                out.append([])
            elif self.compound:  # the stored field order
                crc = combine(crcs[name][i] for name in self._dtype.names)
                out.append([(self.name, lo, hi, hex_digest(crc))])
            else:
                out.append(
                    [(f"{self.name}/{c}", lo, hi, hex_digest(crcs[c][i])) for c in self.columns]
                )
        for key, data in arrays.items():
            self._write(self._ids[key], self._mtypes[key], data, start, stop)
        self.n_written = stop
        if marks:
            self._mark = marks[-1]
        self._crc = {name: crcs[name][-1] for name in self.columns}
        return out

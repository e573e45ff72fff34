"""The analysis file: everything the toolkit derives from a raw session, in one HDF5 file.

Several stages write it in turn (reconstruct or simulate, label, extract, evaluate). An
update never modifies the file in place: a stage's writes are kept in memory and
:meth:`AnalysisFile.close` writes a complete new file beside the old one (unchanged parts
copied across), fsyncs it and renames it atomically over the old one. A crash or an
exception in a later stage therefore never damages earlier results (it loses only that
stage's own work), readers always see a whole version, and the file never accumulates the
dead space HDF5 leaves behind when datasets are replaced. A second writer of the same file
at the same time is refused (lock file ``.NAME.lock``).

Per-take arrays are stored as *ragged tables*: one dataset per column holding the rows of
every take back to back, plus an index (take_id, start, count). 1440 takes then cost a few
dozen HDF5 objects instead of ~10,000 (each costs ~0.2 ms to create on this machine).

Layout, units and the measured cost of an update are in ``docs/analysis-format.md``. Times in
a take are seconds from the raw take's ``start_ns``. The raw session file is never opened
for writing here, and a path holding a raw session is never overwritten.
"""

from __future__ import annotations

import fcntl
import json
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import h5py
import numpy as np

from visemecap import __version__
from visemecap.atomic import atomic_path, remove_stale_temp_files
from visemecap.errors import InputError
from visemecap.face_model import N_PCS
from visemecap.file_kinds import (
    ANALYSIS_FORMAT,
    ANALYSIS_FORMAT_VERSION,
    DAMAGE_ERRORS,
    damaged_file_error,
    open_visemecap_file,
)
from visemecap.hdf5_layout import check_table

LABEL_SOURCES = ("auto", "manual", "truth")
_STR = h5py.string_dtype("utf-8")
_F8, _F4 = np.dtype(np.float64), np.dtype(np.float32)
_NO_START = np.iinfo(np.int64).min

_TAKE_FIELDS = (
    ("take_id", _STR),
    ("order", np.int64),
    ("item", _STR),
    ("kind", _STR),
    ("repetition", np.int64),
    ("speed_spm", np.float64),
    ("sequence", _STR),
    ("start_ns", np.int64),
    ("n_frames", np.int64),
    ("quality_json", _STR),
)
_TAKE_DTYPE = np.dtype(list(_TAKE_FIELDS))
_STORE_INDEX_DTYPE = np.dtype([("take_id", _STR), ("start", np.int64), ("count", np.int64)])
_TAKE_COLUMNS = {name: (dt, ()) for name, dt in _TAKE_FIELDS}
_HISTORY_DTYPE = np.dtype(
    [("stage", _STR), ("utc", _STR), ("software_version", _STR), ("seconds", np.float64)]
)
#: layouts of the compound tables, checked when a file is opened (visemecap.hdf5_layout)
_HISTORY_COLUMNS = {n: (_HISTORY_DTYPE.fields[n][0], ()) for n in _HISTORY_DTYPE.names}
_STORE_INDEX_COLUMNS = {n: (_STORE_INDEX_DTYPE.fields[n][0], ()) for n in _STORE_INDEX_DTYPE.names}

# ragged tables: HDF5 group -> column -> (dtype, row shape; None = taken from the data)
_STORES = {
    "curves": {"times_s": (_F8, ()), "pcs": (_F8, (N_PCS,))},
    "markers3d": {"xyz_mm": (_F4, None)},
    "marker_names": {"name": (_STR, ())},
    "marker_residuals": {"residual_mm": (_F4, None)},
    "head_pose": {"pose": (_F8, (4, 4))},
    "truth/curves": {"times_s": (_F8, ()), "pcs": (_F8, (N_PCS,))},
    "truth/targets": {"targets_pc": (_F8, (N_PCS,)), "produced_pc": (_F8, (N_PCS,))},
    **{
        f"labels/{s}": {"viseme": (_STR, ()), "times_s": (_F8, ()), "confidence": (_F8, ())}
        for s in LABEL_SOURCES
    },
}


# --------------------------------------------------------------------------------------------
# records
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AnalysisMetadata:
    """What an analysis file was derived from. ``speed_spm`` None = mixed speeds;
    ``face_model`` names the face model the PCs refer to (e.g. "visemecap-default-1")."""

    raw_session_path: str
    raw_session_id: str
    speaker: str
    speed_spm: float | None
    simulated: bool
    face_model: str
    software_version: str
    created_utc: str = ""


@dataclass
class TakeCurves:
    """A take's curves. ``times_s`` (n,) s from the take's start, ``pcs`` (n, 7) face-model PC
    weights, ``markers3d`` (n, m, 3) mm head-aligned or None, ``marker_names`` (m names) the
    order of its marker axis, ``marker_residual_mm`` (n, m) each marker sample's triangulation
    residual in mm (0 = filled by cleaning, NaN = missing) or None, ``head_pose`` (n, 4, 4)
    world->head (the transform taking the frame's markers onto the reference head) or None,
    ``quality`` JSON-able flags, ``start_ns`` the raw take's start."""

    take_id: str
    item: str
    kind: str
    repetition: int
    speed_spm: float
    sequence: tuple[str, ...]
    times_s: np.ndarray
    pcs: np.ndarray
    markers3d: np.ndarray | None = None
    head_pose: np.ndarray | None = None
    quality: dict = field(default_factory=dict)
    start_ns: int | None = None
    marker_names: tuple[str, ...] | None = None
    marker_residual_mm: np.ndarray | None = None


@dataclass
class Labels:
    """Viseme labels of a take: ``visemes`` (k names), ``times_s`` (k,) instants in s from the
    take's start, ``source`` auto / manual / truth, ``confidence`` (k,) in [0, 1]."""

    visemes: list[str]
    times_s: np.ndarray
    source: str
    confidence: np.ndarray


@dataclass
class TruthCurves:
    """Simulator ground truth of a take: ``times_s`` (n,), noise-free ``pcs`` (n, 7),
    in-context ``targets_pc`` (k, 7) one row per viseme of the sequence, and optionally
    ``produced_pc`` (k, 7) the PCs actually reached at each viseme's instant."""

    times_s: np.ndarray
    pcs: np.ndarray
    targets_pc: np.ndarray
    produced_pc: np.ndarray | None = None


@dataclass
class EvaluationTable:
    """A named table of results: ``columns`` name -> (n,) array (str columns as object
    arrays of str), in their stored order; ``attrs`` JSON-able settings."""

    name: str
    columns: dict[str, np.ndarray]
    attrs: dict


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
def _now_utc() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _str(v) -> str:
    return v.decode("utf-8") if isinstance(v, bytes) else str(v)


def _check_name(kind: str, name: str) -> None:
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise ValueError(f"{kind} {name!r} is not a valid name (non-empty, no '/')")


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (tuple, set)):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def _to_json(obj) -> str:
    return json.dumps(obj, default=_json_default)


def _array(name: str, value, shape_tail: tuple, dtype=np.float64) -> np.ndarray:
    """``value`` as an array of shape (n, *shape_tail), or ValueError naming it."""
    a = np.asarray(value, dtype=dtype)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        raise ValueError(
            f"{name}: shape {a.shape}, expected (n{''.join(f', {s}' for s in shape_tail)})"
        )
    return a


def _lock_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.lock")


def _lock(path: Path) -> int:
    """Exclusive, non-blocking lock of the analysis file ``path`` (on a lock file beside it,
    so readers of the file itself are never blocked)."""
    try:
        fd = os.open(_lock_path(path), os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise InputError(f"{path}: cannot write in {path.parent} ({exc.strerror})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise InputError(
            f"{path}: another toolkit process is updating this analysis file "
            f"right now; wait for it to finish and run again"
        ) from None
    return fd


# --------------------------------------------------------------------------------------------
# ragged tables
# --------------------------------------------------------------------------------------------
class _Store:
    """Per-take rows of one kind (curves, labels/auto, ...): stored rows from the file opened,
    plus this stage's new or replaced takes, kept in memory until the commit."""

    def __init__(self, name: str, columns: dict, group: h5py.Group | None):
        self.name = name
        self.columns = columns
        self.group = group
        self.index: dict[str, tuple[int, int]] = {}
        self._ds = {}
        if group is not None:
            where = f"{group.file.filename}: /{name}"
            check_table(group, columns, where)
            if "index" not in group:
                raise InputError(f"{where}: its index is missing; the file is damaged")
            check_table(group["index"], _STORE_INDEX_COLUMNS, f"{where}/index")
            self._ds = {c: group[c] for c in columns}
            rows = min(ds.shape[0] for ds in self._ds.values())
            for r in group["index"][()]:
                start, count = int(r["start"]), int(r["count"])
                if start < 0 or count < 0 or start + count > rows:
                    raise InputError(
                        f"{where}: take {_str(r['take_id'])!r} points at rows {start} to "
                        f"{start + count} of {rows}; the file is damaged"
                    )
                self.index[_str(r["take_id"])] = (start, count)
        self.pending: dict[str, dict[str, np.ndarray]] = {}

    def __contains__(self, take_id: str) -> bool:
        if take_id in self.pending:
            return self.pending[take_id] is not None
        return take_id in self.index

    def take_ids(self) -> set[str]:
        return {t for t in set(self.index) | set(self.pending) if t in self}

    def put(self, take_id: str, cols: dict[str, np.ndarray] | None) -> None:
        """New rows of a take (replacing any it had); None removes the take's rows."""
        self.pending[take_id] = cols

    def get(self, take_id: str) -> dict[str, np.ndarray] | None:
        if take_id in self.pending:
            return self.pending[take_id]
        if take_id not in self.index:
            return None
        start, count = self.index[take_id]
        return {c: self._decode(c, self._ds[c][start : start + count]) for c in self.columns}

    def _decode(self, col: str, data: np.ndarray) -> np.ndarray:
        if self.columns[col][0] is _STR:
            return np.array([_str(v) for v in data], dtype=object)
        return data

    def all_rows(self, order: list[str]) -> Iterator[tuple[str, dict]]:
        """(take_id, columns) for every take in ``order`` that has rows, reading each stored
        column once (fast bulk access for exports and stages)."""
        stored = {c: ds[()] for c, ds in self._ds.items()}
        for tid in order:
            if tid in self.pending:
                if self.pending[tid] is not None:
                    yield tid, self.pending[tid]
            elif tid in self.index:
                s, n = self.index[tid]
                yield tid, {c: self._decode(c, stored[c][s : s + n]) for c in self.columns}

    def write(self, dst: h5py.File, order: list[str]) -> None:
        """Write this store into the new file: copied as is when unchanged, else rebuilt with
        rows in take ``order`` (replaced rows dropped, nothing left behind)."""
        if not self.pending:
            if self.group is not None:
                dst.copy(self.group, self.name)  # H5Ocopy: C-level, no round trip through NumPy
            return
        rows = list(self.all_rows(order))
        if not rows:
            return
        g = dst.require_group(self.name)
        counts = np.array([len(next(iter(cols.values()))) for _tid, cols in rows], np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        for col, (dtype, _shape) in self.columns.items():
            data = np.concatenate([cols[col] for _tid, cols in rows])
            if dtype is _STR:
                g.create_dataset(col, data=data.astype(object), dtype=_STR)
            else:
                g.create_dataset(col, data=data.astype(dtype, copy=False))
        index = np.empty(len(rows), _STORE_INDEX_DTYPE)
        index["take_id"] = [tid for tid, _cols in rows]
        index["start"] = starts
        index["count"] = counts
        g.create_dataset("index", data=index)


# --------------------------------------------------------------------------------------------
# the file
# --------------------------------------------------------------------------------------------
class AnalysisFile:
    """An analysis file, opened read-only (``mode="r"``) or for one stage's update
    (``mode="r+"`` and :meth:`create`). Use it as a context manager: leaving the ``with``
    block normally commits a writer's work (new file, atomic rename), an exception discards
    it. :meth:`close` commits, :meth:`discard` drops. Not thread-safe.
    """

    def __init__(
        self,
        path: Path,
        src: h5py.File | None,
        writable: bool,
        *,
        meta: AnalysisMetadata | None = None,
        lock_fd: int | None = None,
        stage: str = "",
        must_not_exist: bool = False,
        fsync: bool = True,
    ):
        self.path = Path(path)
        self._src = src  # the file as opened (None for a new file)
        self.writable = writable
        self._lock_fd = lock_fd
        self._stage = stage
        self._must_not_exist = must_not_exist
        self._fsync = fsync
        self._opened = time.monotonic()
        self._closed = False
        self._library: str | None = None
        self._evaluations: dict[str, tuple[dict, dict]] = {}
        try:
            self._load(meta)
        except InputError:
            self._release()
            raise
        except DAMAGE_ERRORS as exc:
            self._release()
            raise damaged_file_error(self.path, "analysis file", exc) from None

    # -- opening ------------------------------------------------------------------------------
    @classmethod
    def create(
        cls,
        path,
        meta: AnalysisMetadata,
        *,
        overwrite: bool = False,
        stage: str = "create",
        fsync: bool = True,
    ) -> AnalysisFile:
        """Start a new analysis file; nothing is on disk until :meth:`close`.

        Refuses an existing file unless ``overwrite``, and even then only replaces an
        analysis file (never a raw session or a foreign file). ``fsync=False``: the commit
        is not forced to the disk (still atomic against a crash of the process, not against
        a power cut), for a file that can be regenerated."""
        path = Path(path)
        if path.exists():
            if not overwrite:
                raise InputError(f"{path}: already exists; remove it or choose another path")
            open_visemecap_file(path, ANALYSIS_FORMAT).close()  # raw/foreign: InputError
        if not path.parent.is_dir():
            raise InputError(f"{path.parent}: no such folder")
        lock_fd = _lock(path)
        return cls(
            path,
            None,
            True,
            meta=meta,
            lock_fd=lock_fd,
            stage=stage,
            must_not_exist=not overwrite,
            fsync=fsync,
        )

    @classmethod
    def open(cls, path, mode: str = "r", *, stage: str = "update") -> AnalysisFile:
        """Open an analysis file: ``"r"`` read-only, ``"r+"`` for an update committed at
        :meth:`close` (``stage`` names it in /history; through a symbolic link, the file the
        link names is updated and locked). InputError on a missing, corrupt, foreign or raw
        file."""
        path = Path(path)
        if mode not in ("r", "r+"):
            raise ValueError(f"mode must be 'r' or 'r+', got {mode!r}")
        if mode == "r":
            return cls(path, open_visemecap_file(path, ANALYSIS_FORMAT, "r"), False)
        # an update through a symbolic link updates the file it names (the link stays a link)
        # under that file's own lock: a commit onto the link would replace it with a copy
        path = Path(os.path.realpath(path))
        open_visemecap_file(path, ANALYSIS_FORMAT, "r").close()
        lock_fd = _lock(path)
        try:
            src = open_visemecap_file(path, ANALYSIS_FORMAT, "r")  # read again under the lock
        except BaseException:
            os.close(lock_fd)
            raise
        return cls(path, src, True, lock_fd=lock_fd, stage=stage)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.discard()

    def _require_writable(self) -> None:
        if not self.writable or self._closed:
            raise ValueError(f"{self.path} is not open for writing (open it with mode='r+')")

    def _load(self, meta: AnalysisMetadata | None) -> None:
        src = self._src
        if src is None:
            self.metadata = meta
            self.format_version = ANALYSIS_FORMAT_VERSION
            self.software_version = __version__
        else:
            a = src.attrs
            speed = float(a["speed_spm"])
            self.format_version = int(a["format_version"])
            self.software_version = _str(a["software_version"])
            self.metadata = AnalysisMetadata(
                raw_session_path=_str(a["raw_session_path"]),
                raw_session_id=_str(a["raw_session_id"]),
                speaker=_str(a["speaker"]),
                speed_spm=None if np.isnan(speed) else speed,
                simulated=bool(a["simulated"]),
                face_model=_str(a["face_model"]),
                software_version=_str(a["metadata_software_version"]),
                created_utc=_str(a["created_utc"]),
            )
        self._takes: dict[str, dict] = {}
        if src is not None:
            self._check_layout(src)
        if src is not None and "takes" in src:
            for r in src["takes"][()]:
                d = {k: (_str(r[k]) if dt is _STR else r[k].item()) for k, dt in _TAKE_FIELDS}
                self._takes[d["take_id"]] = d
        self._takes_dirty = False
        self._stores = {
            name: _Store(name, cols, src[name] if src is not None and name in src else None)
            for name, cols in _STORES.items()
        }
        curves = self._stores["curves"]
        missing = [t for t in self._takes if t not in curves]
        if missing:
            raise InputError(
                f"{self.path}: take {missing[0]!r} (of {len(missing)}) has no curves in /curves; "
                f"the file is damaged"
            )

    def _check_layout(self, src: h5py.File) -> None:
        """The tables beside the per-take stores (/takes, /history, /evaluation, /library)
        have their expected layout; InputError naming the first that does not."""
        p = self.path
        if "takes" in src:
            check_table(src["takes"], _TAKE_COLUMNS, f"{p}: table /takes")
        if "history" in src:
            check_table(src["history"], _HISTORY_COLUMNS, f"{p}: table /history")
        for name in _STORES:
            head = name.split("/")[0]
            if head in src and not isinstance(src[head], h5py.Group):
                raise InputError(f"{p}: /{head} is not a group; the file is damaged")
        if "evaluation" in src and not isinstance(src["evaluation"], h5py.Group):
            raise InputError(f"{p}: /evaluation is not a group; the file is damaged")
        if "library" in src:
            lib = src["library"]
            if not isinstance(lib, h5py.Dataset) or h5py.check_string_dtype(lib.dtype) is None:
                raise InputError(f"{p}: /library is not a text document; the file is damaged")

    # -- committing -----------------------------------------------------------------------------
    def close(self) -> None:
        """Read-only: close. Writer: write the new version beside the file, fsync it and
        rename it over the file (the commit; before it the file on disk is untouched)."""
        if self._closed:
            return
        if not self.writable:
            self._release()
            return
        try:
            remove_stale_temp_files(self.path)  # of writers that died mid-commit (we hold the lock)
            with atomic_path(
                self.path, overwrite=not self._must_not_exist, fsync=self._fsync
            ) as work:
                with h5py.File(work, "w") as dst:
                    self._write_version(dst)
                if self._src is not None:
                    self._src.close()
        except FileExistsError as exc:
            if exc.filename2 is None:
                raise
            raise InputError(
                f"{self.path}: was created by another process meanwhile; "
                f"this stage's results are left in {exc.filename2}"
            ) from None
        finally:
            self._release()

    def discard(self) -> None:
        """Drop a writer's work: the file on disk stays exactly as it was."""
        if not self._closed:
            self._release()

    def __del__(self):
        # a writer dropped without close() commits nothing; free the lock and the handle
        if not getattr(self, "_closed", True):
            self._release()

    def _release(self) -> None:
        if self._src is not None:
            try:
                self._src.close()
            except Exception:  # noqa: BLE001 - closing a damaged handle must not hide the cause
                pass
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None
        self._closed = True

    def _write_version(self, dst: h5py.File) -> None:
        m = self.metadata
        a = dst.attrs
        a["format"] = ANALYSIS_FORMAT
        a["format_version"] = ANALYSIS_FORMAT_VERSION
        a["software_version"] = __version__
        a["created_utc"] = m.created_utc or _now_utc()
        a["raw_session_path"] = str(m.raw_session_path)
        a["raw_session_id"] = m.raw_session_id
        a["speaker"] = m.speaker
        a["speed_spm"] = np.nan if m.speed_spm is None else float(m.speed_spm)
        a["simulated"] = bool(m.simulated)
        a["face_model"] = m.face_model
        a["metadata_software_version"] = m.software_version
        order = self.takes()
        rows = [self._takes[t] for t in order]
        table = np.empty(len(rows), _TAKE_DTYPE)
        for name, _dt in _TAKE_FIELDS:
            table[name] = [r[name] for r in rows]
        dst.create_dataset("takes", data=table)
        for store in self._stores.values():
            store.write(dst, order)
        if self._library is not None:
            ds = dst.create_dataset("library", data=self._library, dtype=_STR)
            ds.attrs["written_utc"] = _now_utc()
            ds.attrs["software_version"] = __version__
        elif self._src is not None and "library" in self._src:
            dst.copy(self._src["library"], "library")
        eg = dst.create_group("evaluation")
        for name in self.evaluations():
            if name in self._evaluations:
                self._write_evaluation(eg, name, *self._evaluations[name])
            else:
                dst.copy(self._src["evaluation"][name], f"evaluation/{name}")
        history = np.concatenate(
            [
                np.asarray(self._src["history"][()], _HISTORY_DTYPE)
                if self._src is not None and "history" in self._src
                else np.empty(0, _HISTORY_DTYPE),
                np.empty(1, _HISTORY_DTYPE),
            ]
        )
        history[-1] = (self._stage, _now_utc(), __version__, time.monotonic() - self._opened)
        dst.create_dataset("history", data=history)

    def history(self) -> list[dict]:
        """Every committed update: stage, utc, software_version, seconds it took."""
        if self._src is None or "history" not in self._src:
            return []
        return [
            {
                "stage": _str(r["stage"]),
                "utc": _str(r["utc"]),
                "software_version": _str(r["software_version"]),
                "seconds": float(r["seconds"]),
            }
            for r in self._src["history"][()]
        ]

    # -- takes ----------------------------------------------------------------------------------
    def takes(self) -> list[str]:
        """Take ids in the order they were first written."""
        return sorted(self._takes, key=lambda t: self._takes[t]["order"])

    def _check_take(self, take_id: str) -> None:
        if take_id not in self._takes:
            raise InputError(f"{self.path}: no take {take_id!r} ({len(self._takes)} takes)")

    def write_take(self, c: TakeCurves) -> None:
        """Store (or replace) a take's curves; its labels and truth are kept."""
        self._require_writable()
        _check_name("take_id", c.take_id)
        times = _array("times_s", c.times_s, ())
        n = len(times)
        pcs = _array("pcs", c.pcs, (N_PCS,))
        if len(pcs) != n:
            raise ValueError(f"take {c.take_id}: pcs has {len(pcs)} rows, times_s {n}")
        if any(" " in s or not s for s in c.sequence):
            raise ValueError(f"sequence {c.sequence!r}: names must be non-empty without spaces")
        extra = {}
        if c.markers3d is not None:
            m = np.asarray(c.markers3d, dtype=np.float32)
            if m.ndim != 3 or m.shape[0] != n or m.shape[2] != 3:
                raise ValueError(f"markers3d: shape {m.shape}, expected ({n}, n_markers, 3)")
            extra["markers3d"] = {"xyz_mm": m}
            names = c.marker_names or c.quality.get("marker_names")
            if names is not None:
                if len(names) != m.shape[1]:
                    raise ValueError(f"marker_names: {len(names)} names for {m.shape[1]} markers")
                extra["marker_names"] = {"name": np.array([str(x) for x in names], object)}
            if c.marker_residual_mm is not None:
                r = np.asarray(c.marker_residual_mm, dtype=np.float32)
                if r.shape != m.shape[:2]:
                    raise ValueError(f"marker_residual_mm: shape {r.shape}, expected {m.shape[:2]}")
                extra["marker_residuals"] = {"residual_mm": r}
        if c.head_pose is not None:
            h = np.asarray(c.head_pose, dtype=np.float64)
            if h.shape != (n, 4, 4):
                raise ValueError(f"head_pose: shape {h.shape}, expected ({n}, 4, 4)")
            extra["head_pose"] = {"pose": h}
        quality = _to_json(c.quality)
        self._stores["curves"].put(c.take_id, {"times_s": times, "pcs": pcs})
        for name in ("markers3d", "marker_names", "marker_residuals", "head_pose"):
            store = self._stores[name]
            if name in extra:
                store.put(c.take_id, extra[name])
            elif c.take_id in store:  # replaced by curves without them: drop the old ones
                store.put(c.take_id, None)
        old = self._takes.get(c.take_id)
        self._takes[c.take_id] = {
            "take_id": c.take_id,
            "order": old["order"] if old else len(self._takes),
            "item": c.item,
            "kind": c.kind,
            "repetition": int(c.repetition),
            "speed_spm": float(c.speed_spm),
            "sequence": " ".join(c.sequence),
            "start_ns": _NO_START if c.start_ns is None else int(c.start_ns),
            "n_frames": n,
            "quality_json": quality,
        }

    def _curves(self, take_id: str, cols: dict) -> TakeCurves:
        d = self._takes[take_id]
        m = self._stores["markers3d"].get(take_id)
        names = self._stores["marker_names"].get(take_id)
        res = self._stores["marker_residuals"].get(take_id)
        h = self._stores["head_pose"].get(take_id)
        quality = json.loads(d["quality_json"])
        if names is not None:
            names = tuple(names["name"].tolist())
        elif m is not None and "marker_names" in quality:  # files written before the dataset
            names = tuple(quality["marker_names"])
        return TakeCurves(
            take_id=take_id,
            item=d["item"],
            kind=d["kind"],
            repetition=d["repetition"],
            speed_spm=d["speed_spm"],
            sequence=tuple(d["sequence"].split()),
            times_s=cols["times_s"],
            pcs=cols["pcs"],
            markers3d=None if m is None else m["xyz_mm"],
            head_pose=None if h is None else h["pose"],
            quality=quality,
            start_ns=None if d["start_ns"] == _NO_START else d["start_ns"],
            marker_names=names,
            marker_residual_mm=None if res is None else res["residual_mm"],
        )

    def read_take(self, take_id: str) -> TakeCurves:
        """A take's curves as written (markers3d comes back float32)."""
        self._check_take(take_id)
        return self._curves(take_id, self._stores["curves"].get(take_id))

    def iter_takes(self) -> Iterator[TakeCurves]:
        """Every take's curves in order, reading the stored columns once (fast bulk read)."""
        for tid, cols in self._stores["curves"].all_rows(self.takes()):
            yield self._curves(tid, cols)

    def take_info(self, take_id: str) -> dict:
        """A take's row of /takes: item, kind, repetition, speed_spm, sequence, start_ns,
        n_frames, quality_json."""
        self._check_take(take_id)
        return dict(self._takes[take_id])

    # -- labels ---------------------------------------------------------------------------------
    def write_labels(self, take_id: str, labels: Labels) -> None:
        """Store (or replace) a take's labels of one source (auto / manual / truth)."""
        self._require_writable()
        self._check_take(take_id)
        if labels.source not in LABEL_SOURCES:
            raise ValueError(f"label source {labels.source!r} not one of {LABEL_SOURCES}")
        if labels.source == "truth" and not self.metadata.simulated:
            raise ValueError("truth labels belong to simulated data only")
        times = _array("times_s", labels.times_s, ())
        conf = _array("confidence", labels.confidence, ())
        visemes = np.array([str(v) for v in labels.visemes], dtype=object)
        if not (len(visemes) == len(times) == len(conf)):
            raise ValueError(
                f"labels: {len(visemes)} visemes, {len(times)} times, {len(conf)} confidences"
            )
        self._stores[f"labels/{labels.source}"].put(
            take_id, {"viseme": visemes, "times_s": times, "confidence": conf}
        )

    def label_sources(self, take_id: str) -> list[str]:
        """Sources with labels for this take (may include 'truth')."""
        self._check_take(take_id)
        return [s for s in LABEL_SOURCES if take_id in self._stores[f"labels/{s}"]]

    def read_labels(self, take_id: str, prefer=("manual", "auto")) -> Labels | None:
        """Labels of the first source in ``prefer`` that the take has (None if none).
        Truth comes back only when ``prefer`` names it, e.g. ``prefer=("truth",)``."""
        self._check_take(take_id)
        for source in (prefer,) if isinstance(prefer, str) else prefer:
            if source not in LABEL_SOURCES:
                raise ValueError(f"label source {source!r} not one of {LABEL_SOURCES}")
            d = self._stores[f"labels/{source}"].get(take_id)
            if d is not None:
                return Labels(
                    visemes=list(d["viseme"]),
                    times_s=d["times_s"],
                    source=source,
                    confidence=d["confidence"],
                )
        return None

    def iter_labels(self, prefer=("manual", "auto")) -> Iterator[tuple[str, Labels]]:
        """(take_id, Labels) for every take that has labels of a source in ``prefer``
        (first match per take), in take order, with one bulk read per source."""
        prefer = (prefer,) if isinstance(prefer, str) else tuple(prefer)
        found: dict[str, Labels] = {}
        for source in reversed(prefer):  # earlier sources overwrite later ones
            if source not in LABEL_SOURCES:
                raise ValueError(f"label source {source!r} not one of {LABEL_SOURCES}")
            for tid, d in self._stores[f"labels/{source}"].all_rows(self.takes()):
                found[tid] = Labels(list(d["viseme"]), d["times_s"], source, d["confidence"])
        for tid in self.takes():
            if tid in found:
                yield tid, found[tid]

    # -- truth ----------------------------------------------------------------------------------
    def write_truth(self, take_id: str, truth: TruthCurves) -> None:
        """Store a simulated take's ground truth (refused for recorded data)."""
        self._require_writable()
        self._check_take(take_id)
        if not self.metadata.simulated:
            raise ValueError(
                "ground truth belongs to simulated data only; this analysis file "
                "is of a recorded session"
            )
        times = _array("truth times_s", truth.times_s, ())
        pcs = _array("truth pcs", truth.pcs, (N_PCS,))
        targets = _array("truth targets_pc", truth.targets_pc, (N_PCS,))
        produced = (
            np.full_like(targets, np.nan)
            if truth.produced_pc is None
            else _array("truth produced_pc", truth.produced_pc, (N_PCS,))
        )
        if len(pcs) != len(times) or len(produced) != len(targets):
            raise ValueError(
                f"truth of {take_id}: pcs {pcs.shape} vs times {times.shape}, "
                f"produced {produced.shape} vs targets {targets.shape}"
            )
        self._stores["truth/curves"].put(take_id, {"times_s": times, "pcs": pcs})
        self._stores["truth/targets"].put(take_id, {"targets_pc": targets, "produced_pc": produced})

    def read_truth(self, take_id: str) -> TruthCurves | None:
        """A take's ground truth, None when it has none. For checking results only."""
        self._check_take(take_id)
        c = self._stores["truth/curves"].get(take_id)
        if c is None:
            return None
        t = self._stores["truth/targets"].get(take_id)
        produced = t["produced_pc"]
        return TruthCurves(
            times_s=c["times_s"],
            pcs=c["pcs"],
            targets_pc=t["targets_pc"],
            produced_pc=None if np.isnan(produced).all() else produced,
        )

    def truth_takes(self) -> list[str]:
        """Ids of the takes that have ground truth, in take order."""
        have = self._stores["truth/curves"].take_ids()
        return [t for t in self.takes() if t in have]

    # -- library and evaluation -----------------------------------------------------------------
    def write_library(self, library: dict) -> None:
        """Store (or replace) the viseme library as JSON text (NumPy arrays become lists)."""
        self._require_writable()
        self._library = _to_json(library)

    def read_library(self) -> dict | None:
        """The viseme library (as written, arrays as lists), None if none was stored."""
        if self._library is not None:
            return json.loads(self._library)
        if self._src is None or "library" not in self._src:
            return None
        return json.loads(_str(self._src["library"][()]))

    def write_evaluation(self, name: str, columns: dict, attrs: dict | None = None) -> None:
        """Store (or replace) a results table: ``columns`` name -> (n,) numbers, bools or
        strings, all of one length; ``attrs`` JSON-able settings (e.g. mu, experiment)."""
        self._require_writable()
        _check_name("evaluation", name)
        arrays, n = {}, None
        for col, values in columns.items():
            _check_name("column", col)
            a = np.asarray(values)
            if a.ndim != 1:
                raise ValueError(
                    f"evaluation {name!r} column {col!r}: shape {a.shape}, expected (n,)"
                )
            if n is not None and len(a) != n:
                raise ValueError(f"evaluation {name!r}: column {col!r} has {len(a)} rows, not {n}")
            n = len(a)
            arrays[col] = a
        _to_json(attrs or {})  # fail now, not at the commit
        self._evaluations[name] = (arrays, dict(attrs or {}))

    @staticmethod
    def _write_evaluation(parent: h5py.Group, name: str, arrays: dict, attrs: dict) -> None:
        g = parent.create_group(name)
        for col, a in arrays.items():
            if a.dtype.kind in "USO":
                g.create_dataset(col, data=np.array([str(v) for v in a], dtype=object), dtype=_STR)
            else:
                g.create_dataset(col, data=a)
        g.attrs["columns"] = np.array(list(arrays), dtype=_STR)
        g.attrs["attrs_json"] = _to_json(attrs)
        g.attrs["written_utc"] = _now_utc()

    def evaluations(self) -> list[str]:
        """Names of the results tables."""
        stored = (
            set(self._src["evaluation"])
            if self._src is not None and "evaluation" in self._src
            else set()
        )
        return sorted(stored | set(self._evaluations))

    def read_evaluation(self, name: str) -> EvaluationTable:
        """A results table."""
        if name in self._evaluations:
            arrays, attrs = self._evaluations[name]
            return EvaluationTable(name, dict(arrays), dict(attrs))
        if name not in self.evaluations():
            raise InputError(
                f"{self.path}: no evaluation {name!r} (stored: "
                f"{', '.join(self.evaluations()) or 'none'})"
            )
        g = self._src["evaluation"][name]
        cols = {}
        for col in (_str(c) for c in g.attrs["columns"]):
            data = g[col][()]
            if g[col].dtype.kind == "O":
                data = np.array([_str(v) for v in data], dtype=object)
            cols[col] = data
        return EvaluationTable(
            name=name, columns=cols, attrs=json.loads(_str(g.attrs["attrs_json"]))
        )

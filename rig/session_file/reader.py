"""Reading a raw session file (read-only: nothing here writes to a recording).

A take's rows are found by time within the take's own writer segment (the host clock
restarts after a reboot, so times of two segments may overlap). Tables are read through
cached :class:`~.tables.TableReader` objects: the file cannot change while it is open for
reading (a writer would hold HDF5's lock).

With ``verify`` (the default), the rows a take's frames, images, beats and sound are read
from are first checked against their CRC-32 in ``/digests`` (:mod:`.digests`): rows whose
bytes changed since they were written raise :class:`DamagedDataError` (exit 3) naming the
dataset, take and rows, instead of being read. Rows without a checksum (a take cut off by a
crash, a file from before checksums) are read as before.
"""

from __future__ import annotations

import difflib
from pathlib import Path

import h5py
import numpy as np

from visemecap.errors import InputError
from visemecap.file_kinds import (
    DAMAGE_ERRORS,
    RAW_FORMAT,
    damaged_file_error,
    open_visemecap_file,
)
from visemecap.hdf5_layout import check_table

from .digests import (
    FILE,
    ROWS,
    DamagedDataError,
    Digest,
    TakeCheck,
    VerifyReport,
    check_digest,
    check_many,
)
from .layout import (
    AUDIO_BLOCK_COLUMNS,
    BEAT_COLUMNS,
    CLICK_CHECK_COLUMNS,
    DIGEST_COLUMNS,
    DROP_COLUMNS,
    EVENT_COLUMNS,
    SEGMENT_COLUMNS,
    SEGMENT_CONFIG_COLUMNS,
    SYNC_CHECK_COLUMNS,
    SYNC_COLUMNS,
    TAKE_BEAT_NUMBER_COLUMNS,
    TAKE_CLOCK_BOUND_COLUMNS,
    TAKE_END_COLUMNS,
    TAKE_START_COLUMNS,
    TRACKING_COLUMNS,
    VIDEO_FILE_COLUMNS,
    VIDEO_FRAME_COLUMNS,
    audio_sample_columns,
    frame_columns,
    image_columns,
)
from .lock import recorder_of
from .records import (
    TAKE_STATUSES,
    AudioInfo,
    Beats,
    CameraInfo,
    Drops,
    Events,
    FrameTable,
    ImageTable,
    Segment,
    SessionMetadata,
    SyncSamples,
    TakeBeats,
    TakeRecord,
)
from .tables import STR, TableReader, as_str, read_table, valid_rows


def with_repair_hint(exc: InputError, path) -> InputError:
    """``exc`` itself, or for a truncated file (what a writer that failed leaves) the same
    error telling how ``rig repair`` recovers it."""
    if "truncated" not in str(exc):
        return exc
    return InputError(
        f"{exc}. If a rig was recording it when writing failed (disk full, file-size "
        f"limit, I/O error), `rig repair {path} --out REPAIRED.h5` writes a readable copy "
        f"with every finished take (the original is not touched)"
    )


def refuse_if_recording(path) -> None:
    """InputError when a rig holds the session's lock (it is recording it now): reading a
    file being written is refused even when HDF5's own file locking is off."""
    who = recorder_of(path)
    if who is not None:
        raise InputError(
            f"{path}: the file is open for writing by another process (a rig recorder, "
            f"{who}); reading it is refused until the writer closes it. Use the rig's live "
            f"status display, or wait until the session ends."
        )


def _attempt_of(take_id: str, entry: str) -> int | None:
    """The attempt number of ``take_id`` when it is ``entry`` followed by ``-aN``."""
    head, sep, n = take_id.rpartition("-a")
    return int(n) if sep and head == entry and n.isdigit() else None


class RawSession:
    """A raw session file opened read-only. Use :meth:`open`; close with :meth:`close` or ``with``.

    Attributes
    ----------
    path, metadata (SessionMetadata), format_version, software_version (of the writer),
    cameras (dict name -> CameraInfo), takes (list[TakeRecord] in recording order, with
    effective status).
    """

    def __init__(self, f: h5py.File, verify: bool = True):
        self._f = f
        self.path = Path(f.filename)
        self.verify = bool(verify)
        self._digest_list: list[Digest] | None = None
        self._digest_ok: dict[Digest, str | None] = {}
        self._digest_index: dict[str, tuple] = {}  # table -> (starts, stops, digests)
        self._video_tables: dict[str, tuple] = {}
        try:
            self._load()
        except InputError:
            f.close()
            raise
        except DAMAGE_ERRORS as exc:
            f.close()
            raise damaged_file_error(self.path, "raw session file", exc) from None

    @classmethod
    def open(cls, path, verify: bool = True) -> RawSession:
        """Open a raw session read-only; InputError on a missing / truncated / corrupt /
        foreign file or one being written by a live rig. ``verify``: check rows against
        their checksums before reading them (see the module docstring)."""
        refuse_if_recording(path)
        try:
            f = open_visemecap_file(path, RAW_FORMAT, "r")
        except InputError as exc:
            raise with_repair_hint(exc, path) from None
        return cls(f, verify)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        self._f.close()

    # -- loading --------------------------------------------------------------------------
    def _tables(self):
        """(HDF5 path, column layout) of every table the reader may read."""
        yield "beats", BEAT_COLUMNS
        yield "sync_samples", SYNC_COLUMNS
        yield "events", EVENT_COLUMNS
        yield "segments", SEGMENT_COLUMNS
        if "segment_configs" in self._f:  # files from before it have none
            yield "segment_configs", SEGMENT_CONFIG_COLUMNS
        yield "takes/started", TAKE_START_COLUMNS
        yield "takes/ended", TAKE_END_COLUMNS
        if "clock_bound" in self._f["takes"]:  # files from before it have none
            yield "takes/clock_bound", TAKE_CLOCK_BOUND_COLUMNS
        if "beat_numbers" in self._f["takes"]:  # files from before it have none
            yield "takes/beat_numbers", TAKE_BEAT_NUMBER_COLUMNS
        if "digests" in self._f:  # files from before it have none
            yield "digests", DIGEST_COLUMNS
        for name, g in self._f["cameras"].items():
            n_markers = len(g.attrs["marker_names"])
            yield f"cameras/{name}/frames", frame_columns(n_markers)
            yield f"cameras/{name}/drops", DROP_COLUMNS
            yield f"cameras/{name}/sync_checks", SYNC_CHECK_COLUMNS
            if "images" in g:
                h, w = int(g.attrs["height"]), int(g.attrs["width"])
                yield f"cameras/{name}/images", image_columns(h, w)

    def _check_layout(self) -> None:
        """Every table present with its columns' types and shapes (InputError naming the
        first that is not): reads after opening then meet only well-formed tables."""
        for where, columns in self._tables():
            node = self._f.get(where)
            if node is None:
                raise InputError(
                    f"{self.path}: damaged raw session file: table /{where} is missing"
                )
            check_table(node, columns, f"{self.path}: table /{where}")

    def _load(self) -> None:
        self._check_layout()
        a = self._f.attrs
        speed = float(a["speed_spm"])
        self.format_version = int(a["format_version"])
        self.software_version = as_str(a["software_version"])
        self.metadata = SessionMetadata(
            session_id=as_str(a["session_id"]),
            speaker=as_str(a["speaker"]),
            speed_spm=None if np.isnan(speed) else speed,
            rig_config_toml=as_str(self._f["rig_config_toml"][()]),
            software_version=as_str(a.get("metadata_software_version", self.software_version)),
            simulated=bool(a["simulated"]),
            created_utc=as_str(a["created_utc"]),
            notes=as_str(a.get("notes", "")),
        )
        self.cameras = {name: self._camera_info(name, g) for name, g in self._f["cameras"].items()}
        self.audio = self._audio_info()
        self.takes = self._load_takes()
        self._by_id = {t.take_id: t for t in self.takes}
        self._readers: dict[str, TableReader] = {}

    def _camera_info(self, name: str, g: h5py.Group) -> CameraInfo:
        n_markers = len(g.attrs["marker_names"])
        frames = valid_rows(g["frames"], frame_columns(n_markers))
        images = (
            valid_rows(g["images"], ("index", "host_ns", "image", "segment"))
            if "images" in g
            else 0
        )
        drops = read_table(g["drops"], DROP_COLUMNS)
        checks = read_table(g["sync_checks"], SYNC_CHECK_COLUMNS)
        return CameraInfo(
            name=name,
            uri=as_str(g.attrs["uri"]),
            width=int(g.attrs["width"]),
            height=int(g.attrs["height"]),
            nominal_fps=float(g.attrs["nominal_fps"]),
            marker_names=tuple(as_str(m) for m in g.attrs["marker_names"]),
            store_frames=bool(g.attrs["store_frames"]),
            n_frames=frames,
            n_images=images,
            n_drops=len(drops["count"]),
            dropped_frames=int(np.sum(drops["count"])),
            latency_ns=float(checks["latency_ns"][-1]) if len(checks["latency_ns"]) else None,
            spread_ns=float(checks["spread_ns"][-1]) if len(checks["spread_ns"]) else None,
        )

    def _audio_info(self) -> AudioInfo | None:
        if "audio" not in self._f:
            return None
        g = self._f["audio"]
        channels = int(g.attrs["channels"])
        n_samples = valid_rows(g["samples"], audio_sample_columns(channels))
        blocks = read_table(g["blocks"], AUDIO_BLOCK_COLUMNS)
        n_blocks = int(np.sum(blocks["row"] + blocks["n"] <= n_samples))
        return AudioInfo(
            device=as_str(g.attrs["device"]),
            samplerate=int(g.attrs["samplerate"]),
            channels=channels,
            stamp_kind=as_str(g.attrs["stamp_kind"]),
            n_samples=n_samples,
            n_blocks=n_blocks,
        )

    def _load_takes(self) -> list[TakeRecord]:
        g = self._f["takes"]
        starts = read_table(g["started"], TAKE_START_COLUMNS)
        ends = read_table(g["ended"], TAKE_END_COLUMNS)
        end_of = {tid: i for i, tid in enumerate(ends["take_id"])}
        bound_of = {}
        if "clock_bound" in g:  # files from before it have none
            b = read_table(g["clock_bound"], TAKE_CLOCK_BOUND_COLUMNS)
            bound_of = dict(zip(b["take_id"], b["clock_bound_ns"].tolist(), strict=True))
        numbers_of = {}
        if "beat_numbers" in g:  # files from before it have none
            b = read_table(g["beat_numbers"], TAKE_BEAT_NUMBER_COLUMNS)
            for i, tid in enumerate(b["take_id"]):
                numbers_of[tid] = TakeBeats(
                    int(b["first_n"][i]),
                    int(b["last_n"][i]),
                    tuple(int(w) for w in b["missing_n"][i].split() if w.isdigit()),
                    int(b["rejected"][i]),
                )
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
                    clock_bound_ns=bound_of.get(take_id),
                    beats=numbers_of.get(take_id),
                )
            )
        return takes

    # -- takes ----------------------------------------------------------------------------
    def take(self, take_id: str) -> TakeRecord:
        """The take with this id. An id without its attempt (``vcv-aBa-r01`` for
        ``vcv-aBa-r01-a2``) means the entry's latest complete attempt, or its latest attempt
        when none is complete. InputError naming the nearest known ids when there is none."""
        t = self._by_id.get(take_id)
        if t is not None:
            return t
        attempts = [u for u in self.takes if _attempt_of(u.take_id, take_id) is not None]
        if attempts:
            complete = [u for u in attempts if u.status == "complete"] or attempts
            return max(complete, key=lambda u: _attempt_of(u.take_id, take_id))
        near = difflib.get_close_matches(take_id, list(self._by_id), n=3, cutoff=0.6)
        hint = (
            f"; did you mean {', '.join(near)}?"
            if near
            else "; `rig inspect FILE --takes` lists them"
        )
        raise InputError(
            f"{self.path}: no take {take_id!r} ({len(self.takes)} takes in the session){hint}"
        )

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
        """Beats whose mapped host time lies in the take's window, in its segment."""
        start, end, segment = self.take_window(take_id)
        return self.beats(start, end, segment=segment)

    # -- tables -----------------------------------------------------------------------------
    def _reader(self, node, columns: dict) -> TableReader:
        r = self._readers.get(node.name)
        if r is None:
            r = self._readers[node.name] = TableReader(node, columns)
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
        rows = r.window(start_ns, end_ns, segment)
        self._verified(f"/cameras/{camera}/frames", rows, whole=start_ns is end_ns is None)
        data = r.read(rows)
        data.setdefault("markers2d", np.zeros((len(data["index"]), 0, 2), np.float32))
        return FrameTable(**data)

    def _frames_reader(self, camera: str) -> TableReader:
        r = self._readers.get(f"/cameras/{camera}/frames")
        if r is None:
            r = self._reader(
                self._cam_group(camera)["frames"],
                frame_columns(len(self.cameras[camera].marker_names)),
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
        cols = image_columns(info.height, info.width)
        start, stop, step = frame_slice.indices(info.n_images)
        if step != 1:
            raise ValueError("images(): frame_slice step must be 1")
        self._verified(f"/cameras/{camera}/images", slice(start, stop))
        d = read_table(g, cols, slice(start, stop))
        return ImageTable(index=d["index"], host_ns=d["host_ns"], images=d["image"])

    def _audio_group(self) -> h5py.Group:
        if self.audio is None:
            raise InputError(
                f"{self.path}: recorded without audio ([audio] device was off); nothing to export"
            )
        return self._f["audio"]

    def audio_blocks(self) -> dict:
        """Every readable audio block: ``row``, ``n``, ``stream_sample``, ``host_ns``,
        ``flags``, ``segment`` arrays (see docs/raw-session-format.md)."""
        d = read_table(self._audio_group()["blocks"], AUDIO_BLOCK_COLUMNS)
        keep = d["row"] + d["n"] <= self.audio.n_samples
        return {k: v[keep] for k, v in d.items()}

    def audio_samples(self, start_row: int, stop_row: int) -> np.ndarray:
        """Samples ``start_row .. stop_row`` of ``/audio/samples``, (n, channels) int16."""
        g = self._audio_group()["samples"]
        stop_row = min(int(stop_row), self.audio.n_samples)
        self._verified("/audio/samples", slice(int(start_row), stop_row))
        return read_table(g, audio_sample_columns(self.audio.channels), slice(start_row, stop_row))[
            "pcm"
        ]

    def click_checks(self) -> dict:
        """Every take's click check: ``take_id``, ``host_ns``, ``n_beats``, ``n_clicks``,
        ``median_offset_ns``, ``max_abs_offset_ns``, ``segment`` arrays."""
        return read_table(self._audio_group()["click_checks"], CLICK_CHECK_COLUMNS)

    def drops(self, camera: str) -> Drops:
        """Dropped-frame records of a camera."""
        return Drops(**read_table(self._cam_group(camera)["drops"], DROP_COLUMNS))

    def sync_checks(self, camera: str) -> dict:
        """All LED sync checks of a camera: host_ns, latency_ns, spread_ns, segment arrays."""
        return read_table(self._cam_group(camera)["sync_checks"], SYNC_CHECK_COLUMNS)

    def _optional_table(self, camera: str, name: str, columns: dict) -> dict:
        g = self._cam_group(camera)
        if name in g:
            return read_table(g[name], columns)
        return {
            c: ([] if d is STR else np.zeros((0, *shape), d)) for c, (d, shape) in columns.items()
        }

    def video_files(self, camera: str) -> dict:
        """A camera's video files, one row per file started: path (relative to the session
        file's folder), file_number, codec, tracker_restart, opened_host_ns, segment (empty
        when the camera kept no video)."""
        return self._optional_table(camera, "video_files", VIDEO_FILE_COLUMNS)

    def video_frames(self, camera: str) -> dict:
        """Which video frame each frame handed to a camera's encoder is: file_number,
        position (in that file), index (the source's frame number), host_ns, segment."""
        return self._optional_table(camera, "video_frames", VIDEO_FRAME_COLUMNS)

    def tracking_configs(self, camera: str) -> dict:
        """The tracking settings of a camera's 2D rows, one row per writer segment that
        tracked it: host_ns, config_json, segment."""
        return self._optional_table(camera, "tracking", TRACKING_COLUMNS)

    def beats(
        self, start_ns: int | None = None, end_ns: int | None = None, segment: int | None = None
    ) -> Beats:
        """Metronome beats (optionally with start_ns <= host_ns <= end_ns, in ``segment``)."""
        r = self._reader(self._f["beats"], BEAT_COLUMNS)
        rows = r.window(start_ns, end_ns, segment)
        self._verified("/beats", rows, whole=start_ns is end_ns is None)
        return Beats(**r.read(rows))

    def sync_samples(self) -> SyncSamples:
        """All clock-sync round trips."""
        return SyncSamples(**read_table(self._f["sync_samples"], SYNC_COLUMNS))

    def events(self) -> Events:
        """All session events."""
        return Events(**read_table(self._f["events"], EVENT_COLUMNS))

    def segment_configs(self) -> dict[int, str | None]:
        """The rig config TOML text each writer segment ran with (segment -> text; None for
        a segment whose writer did not store it: segment 0 then falls back to
        ``/rig_config_toml``)."""
        out: dict[int, str | None] = {g.segment: None for g in self.segments()}
        if "segment_configs" in self._f:
            d = read_table(self._f["segment_configs"], SEGMENT_CONFIG_COLUMNS)
            out.update(zip((int(x) for x in d["segment"]), d["rig_config_toml"], strict=True))
        if out.get(0) is None:
            out[0] = self.metadata.rig_config_toml
        return out

    def segments(self) -> list[Segment]:
        """Every opening of the file by a writer, in order."""
        d = read_table(self._f["segments"], SEGMENT_COLUMNS)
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

    # -- checksums (rig.session_file.digests) -------------------------------------------------
    @property
    def has_digests(self) -> bool:
        """Whether the file keeps checksums (files from before them do not)."""
        return "digests" in self._f

    def digests(self) -> list[Digest]:
        """Every row of ``/digests`` (empty for a file from before them)."""
        if self._digest_list is None:
            self._digest_list = []
            if self.has_digests:
                d = read_table(self._f["digests"], DIGEST_COLUMNS)
                self._digest_list = [
                    Digest(
                        d["dataset"][i],
                        d["take_id"][i],
                        int(d["start_row"][i]),
                        int(d["stop_row"][i]),
                        d["algorithm"][i],
                        d["digest"][i],
                        int(d["segment"][i]),
                    )
                    for i in range(len(d["dataset"]))
                ]
        return self._digest_list

    def _check_all(self, digests) -> None:
        if digests:
            self._digest_ok.update(check_many(self._f, digests, self.path.parent))

    def _check(self, d: Digest) -> str | None:
        if d not in self._digest_ok:
            self._digest_ok[d] = check_digest(self._f, d, self.path.parent)
        return self._digest_ok[d]

    def _damage_error(self, d: Digest, why: str, whose: str = "") -> DamagedDataError:
        whose = whose or (f"take {d.take_id}" if d.take_id else "session-level data")
        return DamagedDataError(
            f"{self.path}: damaged data in {whose}: {d.dataset} {d.rows}: {why} (the bytes "
            f"changed after the rig wrote them: disk or copy damage). Not read. `rig inspect "
            f"--verify {self.path}` lists every damaged take; `rig repair {self.path} --out "
            f"COPY.h5` writes a copy without them"
        )

    def _verified(self, table: str, rows, whole: bool = False) -> None:
        """Check the digests of the rows ``rows`` (a slice or row numbers) of ``table`` (a
        table's HDF5 path: a record dataset or a group of column datasets) before they are
        read; DamagedDataError at the first mismatch. ``whole``: a read of the table without
        a time window (e.g. every beat, to pick takes' beats from): only the digests of
        complete takes are checked, as only those are analysed (a take `rig repair` withdrew
        must not stop the reading of the others)."""
        if not self.verify or not self.has_digests:
            return
        analysed = {t.take_id for t in self.takes if t.status == "complete"} if whole else None
        index = self._digest_index.get(table)
        if index is None:  # this table's row digests, once: a session may hold 100,000
            mine = [
                d
                for d in self.digests()
                if d.algorithm == ROWS and (d.dataset == table or d.dataset.startswith(table + "/"))
            ]
            index = self._digest_index[table] = (
                np.array([d.start for d in mine], np.int64),
                np.array([d.stop for d in mine], np.int64),
                mine,
            )
            if isinstance(self._f.get(table), h5py.Dataset):  # a record table: small, in one read
                self._check_all([d for d in mine if d not in self._digest_ok])
        if isinstance(rows, slice):
            lo, hi = rows.start or 0, rows.stop or 0
        else:
            rows = np.asarray(rows)
            lo, hi = (int(rows[0]), int(rows[-1]) + 1) if rows.size else (0, 0)
        if hi <= lo:
            return
        starts, stops, mine = index
        todo = [mine[k] for k in np.flatnonzero((starts < hi) & (lo < stops))]
        todo = [d for d in todo if analysed is None or d.take_id in analysed]
        self._check_all([d for d in todo if d not in self._digest_ok])
        for d in todo:
            why = self._digest_ok[d]
            if why is not None:
                raise self._damage_error(d, why)

    def check_video_file(self, path: str) -> None:
        """Before reading a video file (``path`` relative to the session's folder, as in
        :meth:`video_files`): DamagedDataError when it does not match its checksum."""
        if not self.verify:
            return
        for d in self.digests():
            if d.algorithm == FILE and d.dataset == path:
                why = self._check(d)
                if why is not None:
                    takes = [t.take_id for t in self.takes if path in self._take_video_files(t)]
                    whose = f"take {', '.join(takes)}" if takes else "a video file"
                    raise self._damage_error(d, why, whose)

    def _take_video_files(self, t: TakeRecord) -> set[str]:
        """Paths of the video files holding frames of take ``t`` (any camera)."""
        start, end, segment = self.take_window(t.take_id)
        out = set()
        for cam in self.cameras:
            if cam not in self._video_tables:  # read once: verify_all asks for every take
                self._video_tables[cam] = (self.video_frames(cam), self.video_files(cam))
            frames, files = self._video_tables[cam]
            if not len(frames["file_number"]):
                continue
            host, seg = frames["host_ns"], frames["segment"]
            inside = (seg == segment) & (host >= start)
            if end is not None:
                inside &= host <= end
            numbers = set(np.unique(frames["file_number"][inside]).tolist())
            out |= {
                p
                for p, n, s in zip(files["path"], files["file_number"], files["segment"])
                if int(n) in numbers and int(s) == segment
            }
        return out

    def verify_all(self) -> VerifyReport:
        """Check every digest in the file (``rig inspect --verify``): per take ok / damaged /
        unverified, and the session-level checksums."""
        by_take: dict[str, list[Digest]] = {}
        files: dict[str, Digest] = {}
        for d in self.digests():
            if d.algorithm == FILE:
                files[d.dataset] = d
            else:
                by_take.setdefault(d.take_id, []).append(d)

        def run(check: TakeCheck, digests) -> None:
            for d in digests:
                why = self._check(d)
                check.checked += 1
                if why is not None:
                    check.damaged.append((d.dataset, d.rows, why))
            if check.checked:
                check.status = "damaged" if check.damaged else "ok"

        self._check_all([d for d in self.digests() if d not in self._digest_ok])
        session = TakeCheck("", "")
        run(session, by_take.get("", []))
        takes = []
        for t in self.takes:
            c = TakeCheck(t.take_id, t.status)
            own = by_take.get(t.take_id, [])
            run(c, own)
            if own:  # a take without its own checksums stays unverified, videos aside
                for p in sorted(self._take_video_files(t)):
                    if p in files:
                        run(c, [files[p]])
                    else:
                        c.notes.append(f"video file {p}: no checksum (not finished in time)")
            takes.append(c)
        return VerifyReport(self.has_digests, takes, session)

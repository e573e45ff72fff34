"""Writing a raw session file (the rig's only way to write one).

- HDF5's default (earliest) file format, no ``libver='latest'``, no SWMR: a crashed file in
  those modes needs ``h5clear``, which the project never runs;
- every table is append-only (:mod:`.tables`), buffered in memory and written in batches,
  flushed at every take start and end and at least once a second while data is appended, so
  after ``kill -9`` every finished take stays readable;
- a take is a row of ``/takes/started`` when it begins and a row of ``/takes/ended`` when it
  ends, never an edit of what was written;
- every take's end row is flushed together with the take's checksums (``/digests``, see
  :mod:`.digests`): a CRC-32 of exactly the rows each table gained since the previous take
  ended, in two ranges (before the take began, and from then to its end);
- takes that ended before they are written (a simulator's) may be written all at once
  (:meth:`RawSessionWriter.write_finished_takes`): the same rows and checksums, in two
  flushes for all of them;
- every row carries the writer ``segment`` it was written in (one per opening: create or
  resume), because ``CLOCK_MONOTONIC`` restarts after a reboot and times of two segments
  may overlap.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import gc
import os
import re
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import h5py
import numpy as np

from visemecap import __version__
from visemecap.errors import InputError, VisemecapError
from visemecap.file_kinds import RAW_FORMAT, RAW_FORMAT_VERSION

from .digests import ATTRS, FILE, ROWS, attrs_crc, file_crc, hex_digest, rows_crc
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
from .lock import SessionLock
from .reader import RawSession
from .records import TAKE_KINDS, FinishedTake, SessionMetadata, TakeBeats, TakeStart
from .tables import STR, TableWriter, as_str, read_table


class SessionWriteError(VisemecapError):
    """Writing the session file failed (disk full, file-size limit, I/O error): the writer has
    stopped and closed the file; takes ended before the failure are on disk (exit 1)."""

    exit_code = 1


def _guarded(method):
    """Turn an I/O failure inside a writer method into :class:`SessionWriteError`, once: the
    writer then stops touching the file (HDF5's caches may be inconsistent after a failed
    write, and every further write could only make the file worse)."""

    @functools.wraps(method)
    def guarded(self, *args, **kwargs):
        if self.failure is not None:
            raise SessionWriteError(f"{self.path}: writer stopped after: {self.failure}")
        try:
            return method(self, *args, **kwargs)
        except (OSError, RuntimeError) as exc:  # h5py's write errors: EFBIG, ENOSPC, EIO
            self._fail(exc)
            raise SessionWriteError(f"{self.path}: {self.failure}") from None

    return guarded


@contextlib.contextmanager
def _quiet_unraisable():
    """h5py reports errors of objects it frees as 'Exception ignored' tracebacks on stderr:
    after a write failure every freed object repeats that failure, so say nothing."""
    old = sys.unraisablehook
    sys.unraisablehook = lambda _u: None
    try:
        yield
    finally:
        sys.unraisablehook = old


def _io_error_text(exc: BaseException) -> str:
    """The operating system's reason inside one of HDF5's long error texts, e.g.
    "File too large (EFBIG)", else the whole text on one line."""
    text = " ".join(str(exc).split())
    m = re.search(r"errno = (\d+), error message = '([^']*)'", text)
    if m is None:
        return text or type(exc).__name__
    code = int(m.group(1))
    return f"{m.group(2)} ({errno.errorcode.get(code, code)})"


def _now_utc() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def _check_name(kind: str, name: str) -> None:
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise ValueError(f"{kind} {name!r} is not a valid name (non-empty, no '/')")


_VIDEO_TABLES = (
    ("video_files", VIDEO_FILE_COLUMNS, True),
    ("video_frames", VIDEO_FRAME_COLUMNS, False),
    ("tracking", TRACKING_COLUMNS, True),
)


def _segment_col(n: int, segment: int) -> np.ndarray:
    return np.full(n, segment, dtype=np.uint16)


def _check_end_status(status: str) -> None:
    if status not in ("complete", "aborted"):
        raise ValueError(f"end status must be 'complete' or 'aborted', got {status!r}")


def _begin_end(has_row) -> np.ndarray:
    """(n, 2) rows a per-take table holds at each take's begin and end, counted from the
    rows it held before the first, when take i adds one row at its end if ``has_row[i]``."""
    end = np.cumsum(np.asarray(has_row, dtype=np.int64))
    return np.stack([end - np.asarray(has_row, dtype=np.int64), end], 1)


class RawSessionWriter:
    """Writes one raw session file. Use from one thread; call :meth:`close` (or use ``with``).

    Create with :meth:`create` (new file) or :meth:`resume` (append new takes to an existing
    file that reads cleanly). Data is buffered and flushed to the file at every take start
    and end and at least every ``flush_interval_s`` while data is appended. ``fsync`` also
    forces it to the disk at each take end and at close (survives power loss, not only
    ``kill -9``); by default on for recorded sessions, off for simulated ones.

    The writer holds the session's :class:`~.lock.SessionLock` (``<file>.lock``) from opening
    to :meth:`close`: a second writer of the same file is refused (InputError naming the
    holder's pid) whatever ``HDF5_USE_FILE_LOCKING`` says. Pass ``lock=`` an already held
    lock to :meth:`create` / :meth:`resume` to keep it across a read that comes first.
    """

    def __init__(
        self,
        f: h5py.File,
        mode: str,
        *,
        flush_interval_s: float = 1.0,
        fsync: bool | None = None,
        lock: SessionLock | None = None,
        rig_config_toml: str | None = None,
    ):
        self._f = f
        self._lock = lock
        self.path = Path(f.filename)
        self.flush_interval_s = float(flush_interval_s)
        # simulated sessions can be regenerated: no fsync by default (1500 fsyncs cost seconds)
        self.fsync = (not bool(f.attrs["simulated"])) if fsync is None else bool(fsync)
        self._last_flush = time.monotonic()
        self._closed = False
        self._dirty = False
        #: the first I/O error that stopped the writer (str), None while it writes
        self.failure: str | None = None
        f.require_group("cameras")
        takes = f.require_group("takes")
        self._starts = TableWriter(takes, "started", TAKE_START_COLUMNS, True)
        self._ends = TableWriter(takes, "ended", TAKE_END_COLUMNS, True)
        self._bounds = TableWriter(takes, "clock_bound", TAKE_CLOCK_BOUND_COLUMNS, True)
        self._numbers = TableWriter(takes, "beat_numbers", TAKE_BEAT_NUMBER_COLUMNS, True)
        self._segments = TableWriter(f, "segments", SEGMENT_COLUMNS, True)
        self.segment = self._segments.n_rows
        self._configs = TableWriter(f, "segment_configs", SEGMENT_CONFIG_COLUMNS, True)
        self._beats = TableWriter(f, "beats", BEAT_COLUMNS, True)
        self._sync = TableWriter(f, "sync_samples", SYNC_COLUMNS, True)
        self._events = TableWriter(f, "events", EVENT_COLUMNS, True)
        self._digests = TableWriter(f, "digests", DIGEST_COLUMNS, True)
        self._before: list[tuple] = []  # digests of the rows before the open take began
        self._videos: list[str] = []  # video files of this segment not yet checksummed
        self._cameras: dict[str, dict] = {}
        for name, g in f["cameras"].items():
            self._attach_camera(name, g)
        self._audio: dict | None = None
        if "audio" in f:
            self._attach_audio(f["audio"])
        started = read_table(takes["started"], TAKE_START_COLUMNS)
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
        if rig_config_toml:  # an empty text is not stored (it would read as an unfinished row)
            self._configs.append({"segment": [self.segment], "rig_config_toml": [rig_config_toml]})
        self.flush()
        # session-level checksums: this opening's rows, and what create wrote once
        entries = self._marks("")
        if mode == "create":
            entries.append(self._node_digest(f["rig_config_toml"], ROWS))
            entries.append(self._node_digest(f, ATTRS))
        self._add_digests(entries)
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
        lock = options.pop("lock", None) or SessionLock.acquire(path)
        try:
            f = h5py.File(path, "w-")  # default (earliest) file format on purpose, no SWMR
        except OSError as exc:
            lock.release()
            raise InputError(f"{path}: cannot create session file: {exc}") from None
        f.attrs["format"] = RAW_FORMAT
        f.attrs["format_version"] = RAW_FORMAT_VERSION
        f.attrs["software_version"] = __version__
        f.attrs["session_id"] = meta.session_id
        f.attrs["speaker"] = meta.speaker
        f.attrs["speed_spm"] = np.nan if meta.speed_spm is None else float(meta.speed_spm)
        f.attrs["simulated"] = bool(meta.simulated)
        f.attrs["created_utc"] = meta.created_utc or _now_utc()
        f.attrs["notes"] = meta.notes
        f.attrs["metadata_software_version"] = meta.software_version
        # a TOML text can exceed the 64 kB attribute limit: keep it as a scalar string dataset
        f.create_dataset("rig_config_toml", data=meta.rig_config_toml, dtype=STR)
        return cls(f, "create", lock=lock, rig_config_toml=meta.rig_config_toml, **options)

    @classmethod
    def resume(cls, path, **options) -> RawSessionWriter:
        """Open an existing session to append new takes. The file must read cleanly with
        :class:`RawSession` first; existing takes and rows are never rewritten.
        ``rig_config_toml=``: the config this segment runs with (/segment_configs)."""
        lock = options.pop("lock", None) or SessionLock.acquire(path)
        try:
            with RawSession.open(path) as s:
                incomplete = [t.take_id for t in s.takes if t.status == "incomplete"]
            f = h5py.File(path, "r+")
        except InputError:
            lock.release()
            raise
        except OSError as exc:
            lock.release()
            raise InputError(f"{path}: cannot open for appending: {exc}") from None
        w = cls(f, "resume", lock=lock, **options)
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
            "frames": TableWriter(g, "frames", frame_columns(n_markers)),
            "drops": TableWriter(g, "drops", DROP_COLUMNS, True),
            "sync_checks": TableWriter(g, "sync_checks", SYNC_CHECK_COLUMNS, True),
            "images": None,
        }
        # video tables are made when first written: files without video do not carry them
        for key, columns, compound in _VIDEO_TABLES:
            cam[key] = TableWriter(g, key, columns, compound) if key in g else None
        if cam["store_frames"]:
            cam["images"] = TableWriter(g, "images", image_columns(cam["height"], cam["width"]))
        self._cameras[name] = cam

    @_guarded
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
                [as_str(m) for m in g.attrs["marker_names"]],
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
        g.attrs["marker_names"] = np.array(marker_names, dtype=STR)
        g.attrs["store_frames"] = bool(store_frames)
        self._attach_camera(name, g)
        self._add_digests([self._node_digest(g, ATTRS)])
        self.flush()

    def _camera(self, name: str) -> dict:
        try:
            return self._cameras[name]
        except KeyError:
            raise ValueError(
                f"camera {name!r} was not added (add_camera first); known: {sorted(self._cameras)}"
            ) from None

    @_guarded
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

    @_guarded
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

    @_guarded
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

    def _video_table(self, camera: str, key: str) -> TableWriter:
        cam = self._camera(camera)
        if cam[key] is None:
            _, columns, compound = next(v for v in _VIDEO_TABLES if v[0] == key)
            cam[key] = TableWriter(cam["group"], key, columns, compound)
        return cam[key]

    @_guarded
    def add_video_file(
        self,
        camera: str,
        path: str,
        file_number: int,
        codec: str,
        tracker_restart: bool,
        opened_host_ns: int,
    ) -> None:
        """Record that a video file of a camera was started (``path`` relative to the session
        file's folder; ``tracker_restart``: the live tracker started afresh with its first
        frame). Written when the file starts, so a crash leaves the row of its ``.part``."""
        self._video_table(camera, "video_files").append(
            {
                "path": [path],
                "file_number": [file_number],
                "codec": [codec],
                "tracker_restart": [int(bool(tracker_restart))],
                "opened_host_ns": [opened_host_ns],
                "segment": [self.segment],
            }
        )
        self._videos.append(str(path))
        self._flush_if_due()

    @_guarded
    def append_video_frames(self, camera: str, file_number, position, index, host_ns) -> None:
        """Map n frames handed to the video encoder: video file number (n,), frame position
        in that file (n,), the source's frame number (n,) and host ns (n,)."""
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        self._video_table(camera, "video_frames").append(
            {
                "file_number": file_number,
                "position": position,
                "index": index,
                "host_ns": host_ns,
                "segment": _segment_col(len(index), self.segment),
            }
        )
        self._flush_if_due()

    @_guarded
    def add_tracking_config(self, camera: str, config_json: str) -> None:
        """Store the tracking settings (layout, thresholds) this segment's 2D rows of a camera
        are made with, as JSON (``rig.tracking.pipeline.tracking_config_to_json``)."""
        self._video_table(camera, "tracking").append(
            {
                "host_ns": [time.monotonic_ns()],
                "config_json": [config_json],
                "segment": [self.segment],
            }
        )
        self._flush_if_due()

    @_guarded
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

    # -- audio --------------------------------------------------------------------------------
    def _attach_audio(self, g: h5py.Group) -> None:
        self._audio = {
            "group": g,
            "channels": int(g.attrs["channels"]),
            "samples": TableWriter(g, "samples", audio_sample_columns(int(g.attrs["channels"]))),
            "blocks": TableWriter(g, "blocks", AUDIO_BLOCK_COLUMNS, True),
            "click_checks": TableWriter(g, "click_checks", CLICK_CHECK_COLUMNS, True),
        }

    @_guarded
    def add_audio(self, device: str, samplerate: int, channels: int, stamp_kind: str) -> None:
        """Declare the microphone (sample rate in Hz, channels, how block stamps are taken).
        On resume it must match what the session was recorded with."""
        if self._audio is not None:
            g = self._audio["group"]
            old = (int(g.attrs["samplerate"]), int(g.attrs["channels"]))
            if old != (int(samplerate), int(channels)):
                raise InputError(
                    f"{self.path}: audio was recorded at {old[0]} Hz with {old[1]} channel(s); "
                    "it cannot change within a session (start a new session instead)"
                )
            return
        g = self._f.create_group("audio")
        g.attrs["device"] = str(device)
        g.attrs["samplerate"] = int(samplerate)
        g.attrs["channels"] = int(channels)
        g.attrs["stamp_kind"] = str(stamp_kind)
        self._attach_audio(g)
        self._add_digests([self._node_digest(g, ATTRS)])
        self.flush()

    def _audio_tables(self) -> dict:
        if self._audio is None:
            raise ValueError("audio was not added (add_audio first)")
        return self._audio

    @_guarded
    def append_audio(self, stream_sample: int, host_ns: int, pcm, flags: int = 0) -> None:
        """Append one block: ``pcm`` (n, channels) int16 whose first sample is stream sample
        ``stream_sample``, sampled at host ``host_ns`` (ns)."""
        a = self._audio_tables()
        pcm = np.asarray(pcm, dtype=np.int16).reshape(-1, a["channels"])
        row = a["samples"].n_rows
        a["samples"].append({"pcm": pcm})
        a["blocks"].append(
            {
                "row": [row],
                "n": [len(pcm)],
                "stream_sample": [stream_sample],
                "host_ns": [host_ns],
                "flags": [flags],
                "segment": [self.segment],
            }
        )
        self._flush_if_due()

    @_guarded
    def add_click_check(
        self, take_id: str, n_beats: int, n_clicks: int, median_ns: float, max_abs_ns: float
    ) -> None:
        """Store a take's click check: clicks found at its beats and their offset from the
        mapped beats (ns)."""
        self._audio_tables()["click_checks"].append(
            {
                "take_id": [take_id],
                "host_ns": [time.monotonic_ns()],
                "n_beats": [n_beats],
                "n_clicks": [n_clicks],
                "median_offset_ns": [median_ns],
                "max_abs_offset_ns": [max_abs_ns],
                "segment": [self.segment],
            }
        )
        self._flush_if_due()

    # -- metronome and events ---------------------------------------------------------------
    @_guarded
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

    @_guarded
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

    @_guarded
    def add_event(self, host_ns: int, kind: str, message: str) -> None:
        """Record a session event (e.g. metronome-unplugged, camera-stall, disk-low)."""
        self._events.append(
            {"host_ns": [host_ns], "kind": [kind], "message": [message], "segment": [self.segment]}
        )
        self._flush_if_due()

    # -- takes --------------------------------------------------------------------------------
    @_guarded
    def begin_take(self, take: TakeStart) -> None:
        """Start a take (a row of /takes/started). Flushes, so a crash reports it incomplete."""
        _check_name("take_id", take.take_id)
        if self._open_take is not None:
            raise ValueError(
                f"take {self._open_take!r} is still open; end it before beginning {take.take_id!r}"
            )
        self._check_take(take, self._take_ids)
        self._starts.append(self._start_rows([take], self._order, _now_utc()))
        self._order += 1
        self._take_ids.add(take.take_id)
        self._open_take = take.take_id
        self.flush()
        # the rows since the previous take ended: written with this take's end
        self._before = self._marks(take.take_id)
        self._add_digests(self._video_digests())

    @_guarded
    def end_take(
        self,
        take_id: str,
        status: str,
        end_ns: int,
        reason: str = "",
        clock_bound_ns: float | None = None,
        beats: TakeBeats | None = None,
    ) -> None:
        """End the open take as 'complete' or 'aborted' (with a reason). Writes all buffered
        data first, then the take's row of /takes/ended, and flushes (and fsyncs if enabled).
        ``clock_bound_ns``: the beat clock's worst-case error over the take (/takes/clock_bound);
        ``beats``: its beat numbers and gaps (/takes/beat_numbers)."""
        _check_end_status(status)
        if take_id != self._open_take:
            raise ValueError(f"take {take_id!r} is not the open take ({self._open_take!r})")
        # data before the end marker: the end is only on disk once the take's data is
        if clock_bound_ns is not None:
            self._bounds.append(
                {
                    "take_id": [take_id],
                    "clock_bound_ns": [float(clock_bound_ns)],
                    "segment": [self.segment],
                }
            )
        if beats is not None:
            self._numbers.append(
                {
                    "take_id": [take_id],
                    "first_n": [int(beats.first_n)],
                    "last_n": [int(beats.last_n)],
                    "missing": [len(beats.missing)],
                    "missing_n": [" ".join(str(n) for n in beats.missing)],
                    "rejected": [int(beats.rejected)],
                    "segment": [self.segment],
                }
            )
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
        # the take's checksums go into the flush that writes its end row: after a crash there
        # are both or neither (a take with an end row and no checksums reads as unverified)
        self._write_all_pending()
        self._add_digests(self._before + self._marks(take_id) + self._video_digests())
        self._before = []
        self.flush()
        if self.fsync:
            os.fsync(self._f.id.get_vfd_handle())

    def _check_take(self, take: TakeStart, known: set[str]) -> None:
        """ValueError unless ``take`` can begin after the takes ``known`` (their ids)."""
        _check_name("take_id", take.take_id)
        if take.take_id in known:
            raise ValueError(
                f"take {take.take_id!r} already exists in {self.path}; a redo is a "
                f"new take id with supersedes={take.take_id!r}"
            )
        if take.supersedes is not None and take.supersedes not in known:
            raise ValueError(f"take {take.take_id!r} supersedes unknown take {take.supersedes!r}")
        if take.kind not in TAKE_KINDS:
            raise ValueError(f"take kind {take.kind!r} not one of {TAKE_KINDS}")
        if any(" " in s or not s for s in take.sequence):
            raise ValueError(
                f"sequence {take.sequence!r}: viseme names must be non-empty without spaces"
            )

    def _start_rows(self, takes: list[TakeStart], order: int, utc: str) -> dict:
        """The /takes/started rows of ``takes``, numbered from ``order``."""
        return {
            "take_id": [t.take_id for t in takes],
            "order": np.arange(order, order + len(takes)),
            "segment": _segment_col(len(takes), self.segment),
            "prompt": [t.prompt for t in takes],
            "item": [t.item for t in takes],
            "repetition": [int(t.repetition) for t in takes],
            "speed_spm": [float(t.speed_spm) for t in takes],
            "kind": [t.kind for t in takes],
            "sequence": [" ".join(t.sequence) for t in takes],
            "start_ns": [int(t.start_ns) for t in takes],
            "supersedes": [t.supersedes or "" for t in takes],
            "begun_utc": [utc] * len(takes),
        }

    @_guarded
    def write_finished_takes(self, takes: list[FinishedTake]) -> None:
        """Write takes that ended before they are written (a simulator's, which it knows
        whole): the rows and checksums ``begin_take`` + ``end_take`` of each would write,
        equal value for value, in two flushes for all of them instead of two per take.

        The first flush writes the start rows and the takes' clock bounds and beat numbers
        (after a crash there the takes read as incomplete, the earlier ones as they were);
        the second writes every end row with the takes' checksums (``/digests``), as
        ``end_take`` does one take's, then fsyncs if enabled. ``begun_utc`` and
        ``ended_utc`` are the time of this call. Refused (ValueError, nothing written) while
        a take is open, or if any take could not begin or end in this order."""
        if self._open_take is not None:
            raise ValueError(f"take {self._open_take!r} is still open; end it first")
        takes = list(takes)
        known = set(self._take_ids)
        for t in takes:
            self._check_take(t.start, known)
            _check_end_status(t.status)
            known.add(t.start.take_id)
        if not takes:
            return
        n, utc = len(takes), _now_utc()
        ids = [t.start.take_id for t in takes]
        bound = [t for t in takes if t.clock_bound_ns is not None]
        numbered = [t for t in takes if t.beats is not None]
        rows = {
            self._starts: self._start_rows([t.start for t in takes], self._order, utc),
            self._bounds: {
                "take_id": [t.start.take_id for t in bound],
                "clock_bound_ns": [float(t.clock_bound_ns) for t in bound],
                "segment": _segment_col(len(bound), self.segment),
            },
            self._numbers: {
                "take_id": [t.start.take_id for t in numbered],
                "first_n": [int(t.beats.first_n) for t in numbered],
                "last_n": [int(t.beats.last_n) for t in numbered],
                "missing": [len(t.beats.missing) for t in numbered],
                "missing_n": [" ".join(str(m) for m in t.beats.missing) for t in numbered],
                "rejected": [int(t.beats.rejected) for t in numbered],
                "segment": _segment_col(len(numbered), self.segment),
            },
            self._ends: {
                "take_id": ids,
                "end_ns": [int(t.end_ns) for t in takes],
                "status": [t.status for t in takes],
                "reason": [t.reason for t in takes],
                "ended_utc": [utc] * n,
                "segment": _segment_col(n, self.segment),
            },
        }
        # Rows each table has gained by each take's begin (its start row written) and end,
        # where begin_take and end_take would take their checksums: (n, 2) per table.
        k = np.arange(n)
        gained = {
            self._starts: np.stack([k + 1, k + 1], 1),
            self._bounds: _begin_end([t.clock_bound_ns is not None for t in takes]),
            self._numbers: _begin_end([t.beats is not None for t in takes]),
            self._ends: np.stack([k, k + 1], 1),
        }
        digests = {}
        for t in self._tables():
            if t is self._digests or t is self._ends:
                continue
            marks = t.n_rows + gained.get(t, np.zeros((n, 2), np.int64))
            digests[t] = t.append_marked(rows.get(t), marks.ravel())
        self._order += n
        self._take_ids.update(ids)
        self.flush()  # the takes begun, with every row but their ends
        digests[self._ends] = self._ends.append_marked(
            rows[self._ends], (self._ends.n_rows + gained[self._ends]).ravel()
        )
        order = [t for t in self._tables() if t is not self._digests]
        entries = self._video_digests()
        for i, tid in enumerate(ids):
            for phase in (2 * i, 2 * i + 1):  # begin_take's then end_take's, table by table
                entries += [
                    (ds, tid, a, b, ROWS, h) for t in order for ds, a, b, h in digests[t][phase]
                ]
        self._add_digests(entries)
        self.flush()
        if self.fsync:
            os.fsync(self._f.id.get_vfd_handle())

    @property
    def open_take(self) -> str | None:
        """Id of the take begun and not yet ended."""
        return self._open_take

    # -- checksums (rig.session_file.digests) -----------------------------------------------
    def _write_all_pending(self) -> None:
        for t in self._tables():
            t.write_pending()

    def _marks(self, take_id: str) -> list[tuple]:
        """Digest entries of every table's rows written since its last mark (all written:
        call after a flush or :meth:`_write_all_pending`), and new marks here."""
        return [
            (ds, take_id, a, b, ROWS, h)
            for t in self._tables()
            if t is not self._digests
            for ds, a, b, h in t.take_digests()
        ]

    @staticmethod
    def _node_digest(node, algorithm: str) -> tuple:
        if algorithm == ATTRS:
            return (node.name, "", 0, 0, ATTRS, hex_digest(attrs_crc(node)))
        return (node.name, "", 0, 1, ROWS, hex_digest(rows_crc(node, 0, 1)))

    def _video_digests(self) -> list[tuple]:
        """Digests of this segment's video files that the encoder has finished (renamed
        from ``.part``) since the last call; a file still being written waits."""
        out = []
        for rel in list(self._videos):
            p = self.path.parent / rel
            if p.is_file():
                crc, size = file_crc(p)
                out.append((rel, "", 0, size, FILE, hex_digest(crc)))
                self._videos.remove(rel)
        return out

    def _add_digests(self, entries: list[tuple]) -> None:
        if not entries:
            return
        ds, take, a, b, alg, h = zip(*entries, strict=True)
        self._digests.append(
            {
                "dataset": list(ds),
                "take_id": list(take),
                "start_row": list(a),
                "stop_row": list(b),
                "algorithm": list(alg),
                "digest": list(h),
                "segment": _segment_col(len(ds), self.segment),
            }
        )

    # -- flushing -----------------------------------------------------------------------------
    def _tables(self):
        yield from (
            self._segments,
            self._configs,
            self._beats,
            self._sync,
            self._events,
            self._starts,
        )
        yield from (self._bounds, self._numbers, self._ends)
        for cam in self._cameras.values():
            yield from (
                t
                for k in (
                    "frames",
                    "images",
                    "drops",
                    "sync_checks",
                    *(v[0] for v in _VIDEO_TABLES),
                )
                if (t := cam[k]) is not None
            )
        if self._audio is not None:
            # samples before the blocks that point at them: a crash between leaves samples
            # no block names, never a block without its samples
            yield from (self._audio[k] for k in ("samples", "blocks", "click_checks"))
        yield self._digests

    @_guarded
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

    @_guarded
    def flush_if_due(self) -> None:
        """Flush if the last flush is older than ``flush_interval_s`` (call from idle loops)."""
        self._flush_if_due()

    def close(self) -> None:
        """Flush and close. An open take stays without an end (reported incomplete): end it
        first (the rig ends it as aborted on SIGINT/SIGTERM). After an I/O failure the file
        was closed already and this does nothing."""
        if self._closed:
            return
        try:
            # rows since the last take's end (and an open take's, which stays incomplete)
            self._write_all_pending()
            self._add_digests(self._before + self._marks("") + self._video_digests())
            self._before = []
            self.flush()
            if self.fsync:
                os.fsync(self._f.id.get_vfd_handle())
        except SessionWriteError:
            return  # _fail closed the file
        except OSError as exc:
            self._fail(exc)
            raise SessionWriteError(f"{self.path}: {self.failure}") from None
        self._f.close()
        self._closed = True
        self._release_lock()

    def _release_lock(self) -> None:
        if self._lock is not None:
            self._lock.release()

    def _fail(self, exc: BaseException) -> None:
        """Stop after an I/O error: remember it, drop every buffered row and close the file
        without raising (HDF5 writes what it can; what it cannot stays as on disk)."""
        self.failure = _io_error_text(exc)
        self._closed = True
        with _quiet_unraisable():
            for t in self._tables():
                t.discard_pending()
            # HDF5's caches may now disagree with the disk: point its descriptor at /dev/null
            # first, so that closing writes nothing more into the session file
            with contextlib.suppress(Exception):
                null = os.open(os.devnull, os.O_RDWR)
                os.dup2(null, self._f.id.get_vfd_handle())
                os.close(null)
            with contextlib.suppress(Exception):
                self._f.close()
            # the tables hold HDF5 ids; freeing them later would print their errors again
            self._starts = self._ends = self._segments = None
            self._beats = self._sync = self._events = self._digests = None
            self._cameras = {}
            self._audio = None
            gc.collect()
        self._release_lock()

"""The records of a raw session: what the writer is given and what the reader returns.

Times are host ``CLOCK_MONOTONIC`` ns (int64) unless a name says otherwise; every table
record carries the writer ``segment`` its rows were written in.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

TAKE_STATUSES = ("complete", "aborted", "superseded", "incomplete")
TAKE_KINDS = ("vcv", "static", "word")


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
class TakeBeats:
    """A take's beats by the device's numbers: the start beat ``first_n``, the end beat
    ``last_n`` (``first_n`` + the take's beats), the numbers in between that never arrived
    (``missing``: lost on the line; the take's gaps) and how many beat lines the link
    rejected during the take (``rejected``: repeated, backwards or off-tempo numbers)."""

    first_n: int
    last_n: int
    missing: tuple[int, ...] = ()
    rejected: int = 0

    @property
    def gaps(self) -> int:
        return len(self.missing)


@dataclass(frozen=True)
class FinishedTake:
    """A take that ended before it is written (a simulated one, a copy): its start, how it
    ended (``status`` "complete" or "aborted", ``end_ns`` host ns, ``reason``) and what
    ``end_take`` would be given with it (``clock_bound_ns``, ``beats``)."""

    start: TakeStart
    status: str
    end_ns: int
    reason: str = ""
    clock_bound_ns: float | None = None
    beats: TakeBeats | None = None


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
    clock_bound_ns: float | None = None  # beat clock's worst-case error over the take
    beats: TakeBeats | None = None  # the take's beat numbers and gaps (None: not recorded)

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


@dataclass(frozen=True)
class AudioInfo:
    """The microphone as recorded: ``device`` as configured, ``samplerate`` (Hz),
    ``channels``, ``stamp_kind`` (how block time stamps were taken), ``n_samples`` readable
    samples in ``n_blocks`` blocks."""

    device: str
    samplerate: int
    channels: int
    stamp_kind: str
    n_samples: int
    n_blocks: int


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

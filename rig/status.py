"""Live status of a recording, drawn from the daemon's in-memory counters.

Nothing here opens the session file: while the rig writes it (default HDF5 format, no
SWMR), another reader would fail with errno 11. The daemon updates a
:class:`StatusBoard`; a :class:`StatusPrinter` thread draws it every ``interval_s`` to a
terminal (redrawn in place) or, when the stream is not a terminal, as one ``status ...``
log line.
"""

from __future__ import annotations

import shutil
import threading
import time
from collections import deque
from dataclasses import dataclass, field


@dataclass
class CameraStatus:
    """Counters of one camera, updated by its capture thread."""

    name: str
    n_markers: int = 0
    frames: int = 0
    drops: int = 0  # frames recorded as lost (ring full, queue full, source gaps)
    problem: str = ""  # why the camera is not delivering ("" = fine)
    _times: deque = field(default_factory=lambda: deque(maxlen=2000))
    _arrivals: deque = field(default_factory=lambda: deque(maxlen=2000))
    _seen: deque = field(default_factory=lambda: deque(maxlen=2000))

    def frame(self, host_ns: int, markers_seen: int) -> None:
        self.frames += 1
        self._times.append(host_ns)
        self._arrivals.append(time.monotonic_ns())
        self._seen.append(markers_seen)

    def arrived_within(self, window_s: float = 1.0) -> int:
        """Frames that reached the daemon in the last ``window_s`` (by arrival time)."""
        since = time.monotonic_ns() - window_s * 1e9
        return sum(1 for t in list(self._arrivals) if t >= since)

    def fps(self, now_ns: int, window_s: float = 2.0) -> float:
        """Frames per second over the last ``window_s`` (by frame timestamps)."""
        t = [x for x in list(self._times) if x >= now_ns - window_s * 1e9]
        if len(t) < 2:
            return 0.0
        return (len(t) - 1) / max((t[-1] - t[0]) / 1e9, 1e-9)

    def markers_found(self) -> float:
        """Mean markers seen per frame over the recent frames."""
        seen = list(self._seen)[-300:]
        return sum(seen) / len(seen) if seen else 0.0


@dataclass
class StatusBoard:
    """Everything the status line shows (written by the daemon's threads, read by the printer)."""

    cameras: dict[str, CameraStatus] = field(default_factory=dict)
    metronome_connected: bool = False
    metronome_locked: bool = False
    clock_offset_ms: float | None = None  # host minus device clock at the last fit
    drift_ppm: float | None = None
    clock_spread_us: float | None = None
    beats: int = 0
    bad_lines: int = 0
    disk_path: str = "."
    plan_done: int = 0
    plan_total: int = 0
    current: str = ""
    state: str = "starting"
    queue_fill: float = 0.0

    def free_mb(self) -> float:
        return shutil.disk_usage(self.disk_path).free / 1e6

    def lines(self, now_ns: int | None = None) -> list[str]:
        """The status as text lines: rig, metronome, one per camera."""
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        out = [
            f"[{self.state}] plan {self.plan_done}/{self.plan_total}"
            f"{'  ' + self.current if self.current else ''}  disk {self.free_mb():,.0f} MB free"
            f"  writer queue {100 * self.queue_fill:.0f}%"
        ]
        if not self.metronome_connected:
            out.append("metronome: NOT CONNECTED")
        else:
            clock = "no clock fit"
            if self.clock_offset_ms is not None:
                clock = (
                    f"offset {self.clock_offset_ms:+.3f} ms, drift {self.drift_ppm:+.1f} ppm, "
                    f"spread {self.clock_spread_us:.0f} us"
                )
            out.append(
                f"metronome: {'LOCKED' if self.metronome_locked else 'unlocked'}, "
                f"{clock}, beats {self.beats}, bad lines {self.bad_lines}"
            )
        for c in self.cameras.values():
            line = (
                f"camera {c.name}: {c.fps(now_ns):6.1f} fps, frames {c.frames}, drops {c.drops}, "
                f"markers {c.markers_found():.1f}/{c.n_markers}"
            )
            if c.problem:
                line += f"  PROBLEM: {c.problem}"
            out.append(line)
        return out


class StatusPrinter(threading.Thread):
    """Draws a :class:`StatusBoard` every ``interval_s`` until :meth:`stop`."""

    def __init__(self, board: StatusBoard, stream, interval_s: float = 1.0):
        super().__init__(name="status", daemon=True)
        self.board, self.stream, self.interval_s = board, stream, interval_s
        self._stop_event = threading.Event()
        self._drawn = 0
        self.tty = bool(getattr(stream, "isatty", lambda: False)())

    def run(self) -> None:
        while not self._stop_event.wait(self.interval_s):
            self.draw()

    def draw(self) -> None:
        try:
            lines = self.board.lines()
            if self.tty:
                up = f"\x1b[{self._drawn}F" if self._drawn else ""
                self.stream.write(up + "".join(f"\x1b[2K{ln}\n" for ln in lines))
                self._drawn = len(lines)
            else:
                self.stream.write("status " + " | ".join(lines) + "\n")
            self.stream.flush()
        except (OSError, ValueError):
            pass  # the terminal went away: the recording matters more than its display

    def forget(self) -> None:
        """Other text was printed below the status: draw the next one below it."""
        self._drawn = 0

    def stop(self) -> None:
        self._stop_event.set()

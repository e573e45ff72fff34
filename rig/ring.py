"""Frame hand-off from one capture worker process per camera to the recorder.

Frames travel through a shared-memory ring (:class:`FrameRing`): the worker copies each image
once into a slot, and only a small tuple (slot, index, times, flags) goes through a
``multiprocessing`` pipe, about 8x faster than pickling frames through a queue.
The ring is bounded: when the consumer falls ``n_slots`` frames behind, the worker drops new
frames of a live camera and says so (one ``drop`` event with reason ``ring-full`` and the
count, when the run of drops ends) rather than blocking the camera; an unpaced replay
(``pace=fast``) waits for a free slot instead, so nothing is lost. The consumer reads the frame
in place and calls :meth:`CaptureWorker.release` when it is done with it (slots are released in
order).

Optionally the worker also runs the marker tracking (:class:`rig.tracking.pipeline.
MarkerPipeline`) so the cameras are tracked in parallel; the 2D markers and LED brightness
ride in the same slot.

Consumer side::

    w = CaptureWorker("sim:speaker", "left", tracking=cfg)
    w.start()                      # DeviceError if the camera cannot be opened
    while recording:
        item = w.get(timeout_s=0.5)  # CapturedFrame, CaptureEvent or None (nothing yet)
        if isinstance(item, CapturedFrame):
            ... item.record.image, item.markers2d, item.led ...
            w.release()
        elif isinstance(item, CaptureEvent):
            ... item.kind in ('stall', 'drop', 'disconnect', 'end') ...
    w.stop()
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import time
import traceback
from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np

from visemecap.errors import DeviceError, VisemecapError
from visemecap.rig.frames import EndOfStream, FrameRecord, open_source

log = logging.getLogger(__name__)

_HEADER = 64  # bytes: int64 read count, room to spare

#: nice value the frame path asks for (capture workers, and the rig's threads that take
#: their frames and write them): ahead of the video encoders and any other work on the
#: machine, since a read that comes late loses frames in the driver (its few buffers hold
#: ~25 ms at 300 fps) while the encoders have rings of a second
CAPTURE_NICE = -10


def set_priority(nice: int) -> int:
    """Set the calling thread's nice value to ``nice`` (on Linux a thread has its own; the
    threads and processes it starts afterwards inherit it); the value it runs at. Raising
    priority needs root, ``CAP_SYS_NICE`` or ``RLIMIT_NICE`` (systemd's ``LimitNICE=``):
    without it the thread stays as it was."""
    import os
    import threading

    tid = threading.get_native_id()
    with contextlib.suppress(PermissionError):
        os.setpriority(os.PRIO_PROCESS, tid, nice)
    return os.getpriority(os.PRIO_PROCESS, tid)


def raise_priority(nice: int = CAPTURE_NICE) -> int:
    """:func:`set_priority` to ``nice`` unless the thread already runs at that or higher."""
    import os
    import threading

    if os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) <= nice:
        return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    return set_priority(nice)


# puts a session group's nice value back when the process that raised it is gone, however it
# ended (its end of the pipe closes even on SIGKILL); it ignores the terminal's Ctrl-C, which
# reaches the whole foreground process group
_GROUP_RESTORER = r"""
import signal, sys
signal.signal(signal.SIGINT, signal.SIG_IGN)
sys.stdin.read()
try:
    with open(sys.argv[1], "w") as f:
        f.write(sys.argv[2])
except OSError:
    pass
"""


@contextlib.contextmanager
def session_priority(nice: int = CAPTURE_NICE, path: str = "/proc/self/autogroup"):
    """:func:`raise_session_priority` for the ``with`` block, and the group's nice value as it
    was afterwards (the group outlives the rig: it is the terminal's, or the service's), even
    when the rig is killed: a small process of the same session waits for the rig's end and
    then restores it."""
    import subprocess
    import sys

    before = _group_nice(path)
    now = raise_session_priority(nice, path)
    restorer = None
    if before is not None and now is not None and now != before:
        restorer = subprocess.Popen(
            [sys.executable, "-c", _GROUP_RESTORER, path, str(before)],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    try:
        yield now
    finally:
        if restorer is not None:
            with contextlib.suppress(OSError), open(path, "w") as f:
                f.write(str(before))
            restorer.stdin.close()  # it restores the same value once more, and ends
            with contextlib.suppress(subprocess.TimeoutExpired):
                restorer.wait(timeout=5)


def _group_nice(path: str) -> int | None:
    try:
        with open(path) as f:
            return int(f.read().split("nice")[1])
    except (OSError, IndexError, ValueError):
        return None


def raise_session_priority(nice: int, path: str = "/proc/self/autogroup") -> int | None:
    """Lower the nice value of this process's session group to ``nice`` if it is higher; the
    group's nice value (None: no such groups here).

    With Linux's autogroups (``kernel.sched_autogroup_enabled = 1``, the default of most
    desktop kernels) the CPU is first shared between sessions, each weighted by its group's
    nice value, and a thread's own nice value only counts against threads of its session: a
    rig at nice -10 would get no more than any other session (a terminal, a build) unless its
    group is raised too. Needs the same permission as :func:`set_priority`."""
    current = _group_nice(path)  # None: no autogroups
    if current is not None and current > nice:
        with contextlib.suppress(OSError), open(path, "w") as f:  # no permission: as it was
            f.write(str(nice))
        current = _group_nice(path)
    return current


def _check_file_size_limit(size: int) -> None:
    """OSError(EFBIG) before creating a ring the file-size limit (``ulimit -f``) forbids:
    shared memory is a file, and a SharedMemory that fails half-created makes the
    multiprocessing resource tracker print a traceback."""
    import errno
    import resource

    soft, _hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    if soft != resource.RLIM_INFINITY and size > soft:
        raise OSError(
            errno.EFBIG,
            f"the capture ring needs {size} bytes of shared memory, above the file-size "
            f"limit of {soft} bytes (ulimit -f); raise the limit or lower ring_slots",
        )


class FrameRing:
    """A fixed set of frame slots in one shared-memory block.

    Layout: header (consumer's release count), images ``(n_slots, height, width)`` uint8,
    markers ``(n_slots, n_markers, 2)`` float32, led ``(n_slots,)`` float32.
    """

    def __init__(
        self, n_slots: int, height: int, width: int, n_markers: int = 0, name: str | None = None
    ):
        self.n_slots, self.height, self.width, self.n_markers = n_slots, height, width, n_markers
        img = n_slots * height * width
        mk = n_slots * max(n_markers, 1) * 2 * 4
        size = _HEADER + img + mk + n_slots * 4
        if name is None:
            _check_file_size_limit(size)
            self.shm = shared_memory.SharedMemory(create=True, size=size)
            self.owner = True
        else:
            self.shm = shared_memory.SharedMemory(name=name)
            self.owner = False
        buf = self.shm.buf
        self.released = np.ndarray((1,), np.int64, buf, 0)
        self.images = np.ndarray((n_slots, height, width), np.uint8, buf, _HEADER)
        self.markers = np.ndarray((n_slots, max(n_markers, 1), 2), np.float32, buf, _HEADER + img)
        self.led = np.ndarray((n_slots,), np.float32, buf, _HEADER + img + mk)
        if self.owner:
            self.released[0] = 0

    @property
    def name(self) -> str:
        return self.shm.name

    def close(self) -> None:
        # drop views before closing the mapping
        self.released = self.images = self.markers = self.led = None
        self.shm.close()
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass


@dataclass
class CapturedFrame:
    """A frame waiting in the ring. ``record.image`` and ``markers2d`` are views into shared
    memory, valid until :meth:`CaptureWorker.release`; copy what must outlive that.

    Attributes
    ----------
    record : FrameRecord
    markers2d : (n_markers, 2) float32 or None (None when the worker does not track)
    led : float (NaN when not tracked)
    captured_ns : int
        Host time the worker had the frame in the ring.
    """

    record: FrameRecord
    markers2d: np.ndarray | None
    led: float
    captured_ns: int


@dataclass
class CaptureEvent:
    """Something other than a frame.

    kind: ``stall`` (no frame for ``timeout_s``), ``drop`` (``count`` frames dropped after
    frame ``index``, see ``reason``), ``disconnect`` (the source failed; the worker has ended),
    ``end`` (a finite source ran out).
    """

    kind: str
    camera: str
    host_ns: int
    message: str = ""
    index: int = -1
    count: int = 0
    reason: str = ""


#: what sending to the rig raises once the rig process is gone (its end of the pipe closed)
_PARENT_GONE = (BrokenPipeError, ConnectionResetError, EOFError)


def _worker_main(uri, name, options, ring_args, q, stop, tracking, read_timeout_s, nice):
    """Capture loop in the worker process."""
    import cv2

    cv2.setNumThreads(1)  # one process per camera is the parallelism; OpenCV's pool only contends
    ring = None
    source = None
    dropped = None  # (after_index, host_ns, count) of frames dropped since the last one sent

    def report_drops():
        nonlocal dropped
        if dropped is not None:
            q.send(("drop", dropped[1], dropped[0], dropped[2], "ring-full"))
            dropped = None

    try:
        nice = raise_priority(nice) if nice is not None else os.getpriority(os.PRIO_PROCESS, 0)
        pipeline = None
        if tracking is not None:
            from visemecap.rig.tracking.pipeline import MarkerPipeline

            # before the camera streams: making the pipeline compiles its inner loops (or
            # loads them from the cache), and frames would wait in the driver meanwhile
            pipeline = MarkerPipeline(tracking)
        source = open_source(uri, name, **options)
        source.open()
        ring = FrameRing(*ring_args)
        q.send(("ready", source.width, source.height, source.nominal_fps, nice))
        written = 0
        last_index = -1
        paced = getattr(source, "pace", "realtime") != "fast"
        cpu0 = None
        while not stop.is_set():
            try:
                rec = source.read(read_timeout_s)
            except EndOfStream as exc:
                q.send(("end", time.monotonic_ns(), str(exc)))
                break
            if rec is None:
                q.send(("stall", time.monotonic_ns(), f"no frame for {read_timeout_s:.2f} s"))
                continue
            if rec.image.shape != (ring.height, ring.width):
                raise DeviceError(
                    f"camera '{name}' delivered {rec.image.shape[1]}x{rec.image.shape[0]} "
                    f"frames, configured {ring.width}x{ring.height}"
                )
            if not paced:  # a replay waits for the consumer: nothing is lost
                while written - int(ring.released[0]) >= ring.n_slots and not stop.is_set():
                    # the consumer has a ring of frames to work through: waking up often
                    # would only take CPU from it
                    time.sleep(0.002)
            if written - int(ring.released[0]) >= ring.n_slots:
                # a live camera does not wait: drop, and report the run of drops once
                dropped = (
                    (last_index, rec.host_ns, 1)
                    if dropped is None
                    else (dropped[0], dropped[1], dropped[2] + 1)
                )
                last_index = rec.index
                continue
            report_drops()
            if cpu0 is None:
                cpu0 = time.process_time()
            slot = written % ring.n_slots
            ring.images[slot] = rec.image
            led = float("nan")
            if pipeline is not None:
                res = pipeline.process(ring.images[slot], rec.host_ns)
                ring.markers[slot] = res.markers2d
                led = res.led
            q.send(
                (
                    "frame",
                    slot,
                    rec.index,
                    rec.host_ns,
                    rec.sequence,
                    rec.flags,
                    led,
                    time.monotonic_ns(),
                )
            )
            written += 1
            last_index = rec.index
        report_drops()
        if cpu0 is not None:  # the worker's CPU per frame, for benchmarks
            q.send(("stats", time.process_time() - cpu0, written))
    except _PARENT_GONE:
        pass  # the rig died (kill -9): nobody to report to, and nothing to print
    except VisemecapError as exc:
        with contextlib.suppress(*_PARENT_GONE):
            report_drops()
            q.send(("disconnect", time.monotonic_ns(), str(exc)))
    except Exception as exc:  # a bug: report it rather than hang the consumer
        with contextlib.suppress(*_PARENT_GONE):
            report_drops()
            q.send(
                (
                    "disconnect",
                    time.monotonic_ns(),
                    f"capture worker crashed: {exc!r}\n{traceback.format_exc()}",
                )
            )
    finally:
        if source is not None:
            try:
                source.close()
            except Exception:
                pass
        if ring is not None:
            ring.close()


class CaptureWorker:
    """One camera's capture process and its ring (see the module docstring).

    Parameters
    ----------
    uri, name : str
        As for :func:`rig.frames.open_source`.
    options : dict, optional
        Passed to ``open_source`` in the worker (must be picklable).
    n_slots : int
        Ring size in frames (64 at 300 fps is ~0.2 s of slack).
    tracking : TrackingConfig, optional
        Run marker tracking in the worker.
    read_timeout_s : float
        A read waiting this long is reported as a ``stall`` event.
    start_method : str
        ``multiprocessing`` start method; ``spawn`` is safe in a threaded daemon, ``fork``
        starts in a fraction of the time (no re-import of NumPy, OpenCV, SciPy) where the
        parent has no threads yet.
    nice : int, optional
        Nice value the worker asks for (:data:`CAPTURE_NICE` for a live camera, whose driver
        loses frames read late); None: the parent's.
    """

    def __init__(
        self,
        uri: str,
        name: str,
        *,
        options: dict | None = None,
        n_slots: int = 64,
        tracking=None,
        read_timeout_s: float = 1.0,
        start_method: str = "spawn",
        nice: int | None = None,
    ):
        self.uri, self.name = uri, name
        self.options = dict(options or {})
        probe = open_source(uri, name, **self.options)  # validates the URI; does not open
        self.width, self.height, self.nominal_fps = probe.width, probe.height, probe.nominal_fps
        self.n_slots = n_slots
        self.tracking = tracking
        self.n_markers = len(tracking.template_xy) if tracking is not None else 0
        self.read_timeout_s = read_timeout_s
        self._ctx = mp.get_context(start_method)
        self._ring: FrameRing | None = None
        self._proc = None
        self._pending_release = 0
        self.finished = False
        self.cpu_s: float | None = None  # worker CPU from its first frame to stop (after stop())
        self.wanted_nice = nice
        self.nice: int | None = None  # the worker's nice value (after start())
        self.frames_written = 0

    def start(self, timeout_s: float = 60.0) -> None:
        """Start the worker and wait until the camera streams. DeviceError on failure."""
        if self.tracking is not None:
            from visemecap.rig.tracking.pipeline import compile_tracking

            # compiled here once, so the workers (one per camera) load numba's cache rather
            # than each compile the same loops on a fresh checkout
            compile_tracking()
        self._ring = FrameRing(self.n_slots, self.height, self.width, self.n_markers)
        # a one-way pipe, not a Queue: send() writes in the worker's own thread (no feeder
        # thread competing for the GIL), and a full ring bounds what is in flight far below
        # the pipe's buffer, so send() never blocks for long
        self._q, child_end = self._ctx.Pipe(duplex=False)
        self._stop = self._ctx.Event()
        ring_args = (self.n_slots, self.height, self.width, self.n_markers, self._ring.name)
        self._proc = self._ctx.Process(
            target=_worker_main,
            name=f"capture-{self.name}",
            daemon=True,
            args=(
                self.uri,
                self.name,
                self.options,
                ring_args,
                child_end,
                self._stop,
                self.tracking,
                self.read_timeout_s,
                self.wanted_nice,
            ),
        )
        self._proc.start()
        child_end.close()  # so a dead worker reads as end-of-file here
        msg = self._recv(timeout_s)
        if msg is None:
            self.stop()
            raise DeviceError(
                f"camera '{self.name}' ({self.uri}) did not start within {timeout_s:.0f} s"
            )
        if msg[0] != "ready":
            self.stop()
            raise DeviceError(msg[2] if len(msg) > 2 else f"camera '{self.name}' failed to start")
        self.nice = msg[4]
        if self.wanted_nice is not None and self.nice > self.wanted_nice:
            log.warning(
                "event=capture-priority-not-raised camera=%s nice=%d wanted=%d hint=%s",
                self.name,
                self.nice,
                self.wanted_nice,
                "run the rig with CAP_SYS_NICE or a nice limit (systemd LimitNICE=-10) so "
                "other work on the machine cannot delay frame reads",
            )

    def _recv(self, timeout_s: float):
        """One message, or None on timeout or when the worker is gone."""
        try:
            if self._q.poll(timeout_s):
                return self._q.recv()
        except (EOFError, OSError):
            pass
        return None

    def get(self, timeout_s: float = 0.5) -> CapturedFrame | CaptureEvent | None:
        """Next frame or event, or None when nothing arrived within ``timeout_s``."""
        msg = self._recv(timeout_s)
        if msg is None:
            if self._proc is not None and not self._proc.is_alive() and not self.finished:
                self.finished = True
                return CaptureEvent(
                    "disconnect",
                    self.name,
                    time.monotonic_ns(),
                    f"capture worker of camera '{self.name}' exited (code {self._proc.exitcode})",
                )
            return None
        kind = msg[0]
        if kind == "frame":
            _, slot, index, host_ns, seq, flags, led, cap_ns = msg
            rec = FrameRecord(self.name, index, host_ns, seq, flags, self._ring.images[slot])
            mk = self._ring.markers[slot] if self.n_markers else None
            self._pending_release += 1
            return CapturedFrame(rec, mk, led, cap_ns)
        if kind == "drop":
            _, host_ns, after, count, reason = msg
            return CaptureEvent(
                "drop",
                self.name,
                host_ns,
                f"{count} frame(s) dropped: {reason}",
                index=after,
                count=count,
                reason=reason,
            )
        if kind == "stats":
            self.cpu_s, self.frames_written = msg[1], msg[2]
            return None
        if kind in ("disconnect", "end"):
            self.finished = True
        return CaptureEvent(kind, self.name, msg[1], msg[2])

    def release(self, n: int = 1) -> None:
        """Give the oldest ``n`` frames' slots back to the worker."""
        n = min(n, self._pending_release)
        self._pending_release -= n
        self._ring.released[0] += n

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the worker, wait for it, free the ring."""
        if self._proc is not None:
            self._stop.set()
            # drain so the worker is never blocked on a full pipe
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                msg = self._recv(0.05)
                if msg is None:
                    if not self._proc.is_alive():
                        break
                elif msg[0] == "stats":
                    self.cpu_s, self.frames_written = msg[1], msg[2]
            if self._proc.is_alive():
                self._proc.terminate()
            self._proc.join(1.0)
            self._proc = None
            self._q.close()
        if self._ring is not None:
            self._ring.close()
            self._ring = None

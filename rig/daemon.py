"""The recording daemon: supervisor, writer, camera and metronome workers.

Threads and what they own::

    main (supervisor)   signal handlers, the take protocol (rig.takes), disk/duration checks
    writer              the RawSessionWriter: the only thread that touches the session file
    camera-<name>       one per camera: drains its CaptureWorker (a process + shared-memory
                        ring, rig.ring), batches frames, reopens the camera after a failure
    metronome-*         the MetronomeLink's reader and sync threads
    status              draws the StatusBoard (never opens the session file)
    console             the browser console's server (rig.console), when there is one: camera
                        threads hand it their latest frame without waiting
    audio               the microphone's blocks to the writer (rig.audio.recorder), when
                        ``[audio] device`` is not off; each complete take's click check
    video-<name>        a process per camera with ``video`` on (rig.video): encodes every
                        tracked frame losslessly; camera threads hand frames over without
                        waiting (a full encoder ring leaves the frame out of the video, counted)

Everything headed for the file goes through one bounded queue. Frames, beats and sync samples
are put without waiting: when the queue is full (a slow disk) they are dropped *and recorded
as dropped* (``add_drop`` / a ``beats-dropped`` event) so capture never blocks. Take
boundaries and events wait for room (they are rare and must not be lost). Workers stop on an
event plus a queue sentinel. SIGINT/SIGTERM end the current take as aborted, flush and exit 0.
"""

from __future__ import annotations

import logging
import os
import queue
import shutil
import signal
import socket
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from visemecap import __version__
from visemecap.errors import DeviceError, InputError, VisemecapError
from visemecap.rig.config import CameraConfig, RigConfig, VirtualMetronomeConfig
from visemecap.rig.config_changes import camera_changes
from visemecap.rig.frames import FrameFlags
from visemecap.rig.metronome.clock import ClockMap
from visemecap.rig.metronome.link import Beat, MetronomeLink
from visemecap.rig.plan import build_plan
from visemecap.rig.session_file import RawSession, RawSessionWriter, SessionMetadata, TakeStart
from visemecap.rig.session_file.lock import SessionLock
from visemecap.rig.status import CameraStatus, StatusBoard, StatusPrinter
from visemecap.rig.takes import Operator, Problem, Stop, TakeProtocol

log = logging.getLogger("visemecap.rig.daemon")
_SENTINEL = None


def sd_notify(message: str) -> None:
    """Tell systemd (``Type=notify``) our state, e.g. ``READY=1`` or ``STATUS=...``."""
    addr = os.environ.get("NOTIFY_SOCKET")
    if not addr:
        return
    if addr.startswith("@"):
        addr = "\0" + addr[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            s.sendto(message.encode(), addr)
    except OSError as exc:
        log.warning("event=sd-notify-failed error=%r", str(exc))


def start_virtual_metronome(cfg: VirtualMetronomeConfig, link_path: str | None = None):
    """Start the in-process virtual metronome a ``port = "sim"`` config asks for."""
    from visemecap.simulators.metronome import VirtualMetronome

    return VirtualMetronome(
        ppm=cfg.ppm,
        jitter_ms=cfg.jitter_ms,
        start_us=cfg.start_us,
        drop_rate=cfg.drop_rate,
        corrupt_rate=cfg.corrupt_rate,
        boot_s=cfg.boot_s,
        seed=cfg.seed,
        link_path=link_path,
    ).start()


#: the virtual metronome's temporary folders: PREFIX + pid of the rig + "-" + random
SIM_FOLDER_PREFIX = "visemecap-metronome-"


def virtual_metronome_folder() -> tempfile.TemporaryDirectory:
    """A temporary folder for the virtual metronome's port link, named with this process's
    pid; the folders of rigs that died without removing theirs (``kill -9``) go first."""
    remove_stale_metronome_folders()
    return tempfile.TemporaryDirectory(prefix=f"{SIM_FOLDER_PREFIX}{os.getpid()}-")


def remove_stale_metronome_folders() -> list[Path]:
    """Remove the virtual-metronome folders whose rig process is gone; returns them."""
    removed = []
    for p in Path(tempfile.gettempdir()).glob(f"{SIM_FOLDER_PREFIX}*-*"):
        pid = p.name[len(SIM_FOLDER_PREFIX) :].split("-")[0]
        if not pid.isdigit():
            continue  # not one of ours (or from before the pid was in the name)
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
        except PermissionError:  # alive, another user's
            pass
    return removed


@dataclass(frozen=True)
class RecordOptions:
    """What ``rig record`` asks for (see ``rig record --help``)."""

    out: Path
    speaker: str = "anonymous"
    speed_spm: int | None = None
    plan: str = "vcv"
    reps: int | None = None
    items: int | None = None
    duration_s: float | None = None
    no_prompt: bool = False
    quiet: bool = False  # no periodic status line (errors and warnings still show)
    force: bool = False  # resume with other cameras than the session's


def is_live(camera: CameraConfig) -> bool:
    """Whether a camera is a live device (``v4l2:``), whose driver loses frames that are read
    late: its capture path runs at raised priority. ``sim:`` and ``file:`` sources are
    simulations and replays (a sim camera renders in its worker: raised, it would take the
    CPU from a simulated metronome on the same machine)."""
    return camera.uri.startswith("v4l2:")


class WriterThread(threading.Thread):
    """Executes ``(method, args)`` on the session writer until the sentinel arrives."""

    def __init__(self, writer: RawSessionWriter, q: queue.Queue, live: bool = False):
        super().__init__(name="writer", daemon=True)
        self.writer, self.q = writer, q
        self.live = live  # frames from live cameras: run at their priority
        self.error: BaseException | None = None
        # small records (drops, events) that found the queue full: never lost, never waited for
        self.backlog: deque = deque()

    def _do(self, op) -> None:
        if self.error is not None:
            return  # the file is no longer writable: drain
        name, args = op
        try:
            getattr(self.writer, name)(*args)
        except Exception as exc:  # ENOSPC, I/O error: the supervisor stops
            self.error = exc
            log.error("event=writer-failed op=%s error=%r", name, str(exc))
            return
        if name == "end_take":  # the take's end row is in the file now (flushed)
            log.info("event=take-saved take_id=%s status=%s", args[0], args[1])

    def _drain_backlog(self) -> None:
        while self.backlog:
            self._do(self.backlog.popleft())

    def run(self) -> None:
        from visemecap.rig.ring import raise_priority

        if self.live:  # the camera threads wait for this one when its queue is full
            raise_priority()
        while True:
            self._drain_backlog()
            try:
                op = self.q.get(timeout=0.2)
            except queue.Empty:
                op = ("flush_if_due", ())
            if op is _SENTINEL:
                break
            self._do(op)
        self._drain_backlog()
        try:
            if self.error is None:
                self.writer.close()
        except Exception as exc:
            self.error = self.error or exc
            log.error("event=writer-close-failed error=%r", str(exc))


class CameraThread(threading.Thread):
    """Drains one camera's capture worker into frame batches for the writer."""

    def __init__(self, daemon: Daemon, cfg: CameraConfig):
        super().__init__(name=f"camera-{cfg.name}", daemon=True)
        self.d, self.cfg = daemon, cfg
        self.live = is_live(cfg)
        self.status = CameraStatus(cfg.name)
        self.worker = None
        self.tracking = None
        self.marker_names: list[str] = []
        self.enqueued_through_ns = 0
        self.flush_soon = threading.Event()
        self._batch: list[tuple] = []
        self._images: list[tuple[int, int, np.ndarray]] = []
        self._batch_started = 0.0
        self._last_seq: int | None = None
        self._last_index = -1
        self._frame_count = 0
        self.nominal_fps = 0.0
        self.prompted = False  # the source can be told what is prompted (sim:prompted)
        self.prompts = None  # ... through this queue into its capture process
        self.replay = False  # a file: source (played on the session's common replay clock)
        self._replay_started = False
        self.exposure_s = None  # the source's exposure time, when it knows it (sharper onsets)
        self.led_trace: deque = deque()  # (host_ns, LED brightness) of recent frames
        self.sync_diffs: list[np.ndarray] = []  # onset - beat (ns) of every take's check
        self.triggered = None  # a TriggeredFrames on cameras.trigger = "external"
        self.trigger_queue = None  # a sim: camera's trigger input (the schedule, per train)
        self._mismatch_told = False
        # lossless video (cfg.video): an encoder process fed without waiting (rig.video)
        self.video = None
        self.video_cuts: deque = deque()  # host_ns after which the next frame starts a file
        self._video_file = -1
        self._video_rel = ""
        self._video_pos = 0
        self._video_rows: list[tuple[int, int, int, int]] = []
        self._video_missing = 0

    # --- worker lifecycle ------------------------------------------------------------------
    def prepare(self) -> tuple[int, int, float]:
        """Probe the source (size, rate, tracking layout) without opening it."""
        from visemecap.rig.frames import open_source

        probe = open_source(self.cfg.uri, self.cfg.name)
        if self.cfg.track:
            self.tracking = camera_tracking(self.cfg, probe)
            self.marker_names = list(self.tracking.marker_names)
        self.status.n_markers = len(self.marker_names)
        self.nominal_fps = float(probe.nominal_fps)
        self.exposure_s = getattr(probe, "exposure_s", None)
        if self.cfg.trigger == "external":
            from visemecap.rig.genlock import TriggeredFrames

            delay_ms = self.cfg.trigger_delay_ms
            delay_s = getattr(probe, "trigger_delay_s", 0.0) if delay_ms is None else delay_ms / 1e3
            self.triggered = TriggeredFrames(delay_s * 1e9, 0.5e9 * (self.exposure_s or 0.0))
        # enough LED history for the longest take with its count-in, at the nominal rate
        self.led_trace = deque(maxlen=int(self.nominal_fps * 120) + 1)
        self.prompted = hasattr(probe, "on_prompt")
        from visemecap.rig.cameras.file import FileSource

        self.replay = isinstance(probe, FileSource)
        if self.cfg.video != "off":
            from visemecap.rig.video import VideoRecorder

            self.video = VideoRecorder(
                self.cfg.name,
                self.cfg.video,
                probe.width,
                probe.height,
                probe.nominal_fps,
                n_slots=self.cfg.video_slots,
                fsync=self.d.cfg.recording.fsync,
            )
            self.video.start()
        return probe.width, probe.height, probe.nominal_fps

    def open_worker(self) -> None:
        from visemecap.rig.ring import CAPTURE_NICE, CaptureWorker

        options = self.d.prompt_options(self) if self.prompted else self._replay_options()
        if self.triggered is not None and self.cfg.uri.startswith("sim:"):
            options = {**(options or {}), "trigger": self.d.trigger_input(self)}
        w = CaptureWorker(
            self.cfg.uri,
            self.cfg.name,
            tracking=self.tracking,
            n_slots=self.cfg.ring_slots,
            options=options,
            nice=CAPTURE_NICE if self.live else None,
        )
        w.start()
        self.worker = w
        self._last_seq = None
        # a new capture worker tracks afresh: its frames start a video file of their own
        self._next_video_file(tracker_restart=True)

    def _replay_options(self) -> dict | None:
        """A ``file:`` replay's first open starts on the session's common replay clock, so
        two videos recorded together play together (frame k of each at the same host time);
        a reopen after the end plays on from its own open."""
        if not self.replay or self._replay_started:
            return None
        self._replay_started = True
        return {"start_ns": self.d.replay_start_ns}

    def close_worker(self) -> None:
        self._end_video_file()
        if self.worker is not None:
            try:
                self.worker.stop()
            except Exception as exc:
                log.warning("event=camera-stop-failed camera=%s error=%r", self.cfg.name, str(exc))
            self.worker = None

    # --- loop ------------------------------------------------------------------------------
    def run(self) -> None:
        from visemecap.rig.ring import raise_priority

        if self.live:  # frames wait in the capture ring until this thread takes them
            raise_priority()
        d = self.d
        retry_at = 0.0
        while not d.stopping.is_set():
            if self.worker is None:
                if time.monotonic() < retry_at:
                    d.stopping.wait(0.05)
                    continue
                try:
                    self.open_worker()
                    d.camera_back(self)
                except VisemecapError as exc:
                    self.status.problem = f"cannot open: {exc}"
                    retry_at = time.monotonic() + d.cfg.recording.device_retry_s
                    continue
                except OSError as exc:  # no shared memory for the ring: capture cannot run
                    log.error("event=camera-failed camera=%s error=%r", self.cfg.name, str(exc))
                    self.status.problem = f"cannot capture: {exc}"
                    return
            item = self.worker.get(timeout_s=0.05)
            if item is None:
                pass
            elif hasattr(item, "record"):
                self._frame(item)
            else:
                self._event(item)
                if item.kind in ("disconnect", "end"):
                    self._flush()
                    self.close_worker()
                    retry_at = time.monotonic() + d.cfg.recording.device_retry_s
            if self._batch and (
                len(self._batch) >= d.cfg.recording.frame_batch
                or self.flush_soon.is_set()
                or time.monotonic() - self._batch_started > 0.25
            ):
                self._flush()
            if self.flush_soon.is_set() and not self._batch:
                self.flush_soon.clear()
        self._flush()
        self.close_worker()
        self.stop_video()

    def _frame(self, item) -> None:
        rec = item.record
        if self.triggered is not None:
            self._trigger_time(rec)
        n_m = len(self.marker_names)
        markers = (
            np.array(item.markers2d[:n_m], dtype=np.float32)
            if n_m and item.markers2d is not None
            else np.full((n_m, 2), np.nan, np.float32)
        )
        seq = -1 if rec.sequence is None else int(rec.sequence)
        if seq >= 0 and self._last_seq is not None and seq > self._last_seq + 1:
            lost = seq - self._last_seq - 1
            self.status.drops += lost
            self.d.soon(
                "add_drop", self.cfg.name, self._last_index, int(rec.host_ns), lost, "source-gap"
            )
        self._last_seq = seq if seq >= 0 else self._last_seq
        self._last_index = int(rec.index)
        if not self._batch:
            self._batch_started = time.monotonic()
        self._batch.append(
            (int(rec.index), int(rec.host_ns), seq, int(rec.flags), markers, float(item.led))
        )
        if np.isfinite(item.led):
            self.led_trace.append((int(rec.host_ns), float(item.led)))
        if self.cfg.store_every and self._frame_count % self.cfg.store_every == 0:
            self._images.append((int(rec.index), int(rec.host_ns), np.array(rec.image)))
        self._frame_count += 1
        if self.video is not None:
            self._video_frame(int(rec.index), int(rec.host_ns), rec.image)
        if self.d.console is not None:  # a strided copy a few times a second; never waits
            self.d.console.offer_frame(
                self.cfg.name, rec.index, rec.host_ns, rec.image, markers, item.led
            )
        self.worker.release()
        seen = int(np.isfinite(markers[:, 0]).sum()) if n_m else 0
        self.status.frame(int(rec.host_ns), seen)
        if self.status.problem:
            self.status.problem = ""

    def _trigger_time(self, rec) -> None:
        """A triggered frame's time: its pulse on the beat clock (docs/metronome.md)."""
        link = self.d.link
        t = self.triggered.frame_time(
            int(rec.host_ns),
            link.frame_train if link else None,
            link.clock.fit if link else None,
        )
        if t is not None:
            rec.host_ns = t
            rec.flags = int(rec.flags) | FrameFlags.TRIGGERED
        elif self.triggered.mismatched and not self._mismatch_told:
            self._mismatch_told = True
            self.d.event(
                "trigger-mismatch",
                f"{self.cfg.name}: a frame's timestamp less the trigger delay "
                f"({self.triggered.delay_ns / 1e6:.3f} ms) is more than a quarter period from "
                "any trigger pulse: is the camera on external trigger, and is "
                "cameras.trigger_delay_ms right? Such frames keep their own timestamps",
                wait=False,
            )

    def _event(self, ev) -> None:
        name = self.cfg.name
        if ev.kind == "drop":
            self.status.drops += ev.count
            self.d.soon(
                "add_drop",
                name,
                int(ev.index),
                int(ev.host_ns),
                int(ev.count),
                ev.reason or "dropped",
            )
        elif ev.kind == "stall":
            self.status.problem = f"stalled: {ev.message}"
            self.d.event("camera-stall", f"{name}: {ev.message}", ev.host_ns, wait=False)
        else:
            self.status.problem = f"{'lost' if ev.kind == 'disconnect' else 'ended'}: {ev.message}"
            self.d.event(
                "camera-lost", f"{name}: {ev.message.splitlines()[0]}", ev.host_ns, wait=False
            )

    def _flush(self) -> None:
        if not self._batch:
            return
        b, self._batch = self._batch, []
        idx = np.array([x[0] for x in b], np.int64)
        host = np.array([x[1] for x in b], np.int64)
        args = (
            self.cfg.name,
            idx,
            host,
            np.array([x[2] for x in b], np.int64),
            np.array([x[3] for x in b], np.uint32),
            np.stack([x[4] for x in b]).astype(np.float32).reshape(len(b), -1, 2),
            np.array([x[5] for x in b], np.float32),
        )
        if not self.d.data("append_frames", *args):
            self.status.drops += len(b)
            self.d.soon(
                "add_drop",
                self.cfg.name,
                int(idx[0]) - 1,
                int(host[0]),
                len(b),
                "writer-queue-full",
            )
        if self._images:
            imgs, self._images = self._images, []
            ok = self.d.data(
                "append_images",
                self.cfg.name,
                np.array([x[0] for x in imgs]),
                np.array([x[1] for x in imgs], np.int64),
                np.stack([x[2] for x in imgs]),
            )
            if not ok:
                self.d.event(
                    "images-dropped",
                    f"{self.cfg.name}: {len(imgs)} stored frames not written (writer queue full)",
                    wait=False,
                )
        self._flush_video_rows()
        self.enqueued_through_ns = int(host[-1])

    # --- video (rig.video) -----------------------------------------------------------------
    def _video_frame(self, index: int, host_ns: int, image) -> None:
        """Hand one frame to the encoder (never waits: a full encoder ring leaves the frame
        out of the video, counted); the first frame after a take's end starts a new file."""
        if self.video_cuts and host_ns > self.video_cuts[0]:
            while self.video_cuts and host_ns > self.video_cuts[0]:
                self.video_cuts.popleft()
            self._next_video_file(tracker_restart=False)
        if self.video.offer(image):
            self._video_rows.append((self._video_file, self._video_pos, index, host_ns))
            self._video_pos += 1
        else:
            self._video_missing += 1

    def _next_video_file(self, tracker_restart: bool) -> None:
        if self.video is None:
            return
        from visemecap.rig.video import video_file_path

        self._end_video_file()
        self._video_file += 1
        self._video_rel = video_file_path(
            self.d.opts.out, self.cfg.name, self.d.segment, self._video_file, self.video.codec
        )
        self.d.soon(
            "add_video_file",
            self.cfg.name,
            self._video_rel,
            self._video_file,
            self.video.codec.name,
            tracker_restart,
            time.monotonic_ns(),
        )
        self.video.open_file(Path(self.d.opts.out).resolve().parent / self._video_rel)
        self._video_pos = 0

    def _end_video_file(self) -> None:
        if self.video is None or not self.video.file_open:
            return
        self._flush_video_rows()
        self.video.close_file()
        if self._video_missing:
            self.d.event(
                "video-dropped",
                f"{self.cfg.name}: {self._video_missing} frames left out of {self._video_rel} "
                f"(the encoder fell {self.cfg.video_slots} frames behind, video_slots)",
                wait=False,
            )
            self._video_missing = 0

    def _flush_video_rows(self) -> None:
        if self._video_rows:
            rows, self._video_rows = np.array(self._video_rows, np.int64), []
            self.d.soon("append_video_frames", self.cfg.name, *rows.T)
        if self.video is not None:
            self._video_messages(self.video.poll())

    def _video_messages(self, messages) -> None:
        for msg in messages:
            if msg[0] == "failed":
                self.d.event(
                    "video-failed",
                    f"{self.cfg.name}: writing {msg[1]} failed ({msg[2]}); no more video from "
                    "this camera in this run (tracking goes on)",
                    wait=False,
                )
                self.video.stop(timeout_s=5.0)
                self.video = None
                return

    def stop_video(self) -> None:
        """Finish the video file and end the encoder (it drains its ring first)."""
        if self.video is not None:
            self._end_video_file()
            self._video_messages(self.video.stop())
            self.video = None


def camera_tracking(cfg: CameraConfig, probe):
    """The tracking config of a ``track = true`` camera: from its layout file, else the
    source's own (``sim:`` sources know their layout).

    Raises
    ------
    InputError
        No layout for a source that has none of its own, or a layout made at another size.
    """
    if cfg.layout:
        from visemecap.rig.tracking.marker_layout import load_layout

        layout = load_layout(cfg.layout)
        if (layout.width, layout.height) != (probe.width, probe.height):
            raise InputError(
                f"camera {cfg.name}: layout {cfg.layout} was made at {layout.width}x"
                f"{layout.height}, the camera gives {probe.width}x{probe.height}; run rig layout "
                "again at this size"
            )
        return layout.tracking_config()
    if hasattr(probe, "tracking_config"):
        return probe.tracking_config()
    raise InputError(
        f"camera {cfg.name} ({cfg.uri}) has track = true but no marker layout: make one with "
        "`rig layout --config CONFIG --out DIR` and record with `--layout DIR` (or "
        "`layout = PATH` in its [[cameras]] table), or set track = false"
    )


class Daemon:
    """One recording session (see the module docstring). ``run()`` returns the exit code."""

    def __init__(
        self,
        cfg: RigConfig,
        opts: RecordOptions,
        operator_in=None,
        prompt_out=None,
        status_out=None,
        console=None,
    ):
        """``console``: a :class:`~visemecap.rig.console.feed.ConsoleFeed` to publish the
        state and the latest frames to and take operator commands from (None: no console)."""
        import sys

        self.cfg, self.opts = cfg, opts
        self.operator_in = operator_in if operator_in is not None else sys.stdin
        self.prompt_out = prompt_out or sys.stdout
        self.status_out = status_out or sys.stderr
        self.console = console
        self.stopping = threading.Event()
        self.q: queue.Queue = queue.Queue(maxsize=cfg.recording.queue_items)
        self.beats: queue.Queue[Beat] = queue.Queue(maxsize=256)
        self.board = StatusBoard(disk_path=str(Path(opts.out).resolve().parent))
        self.cameras: list[CameraThread] = []
        self.link: MetronomeLink | None = None
        self.sim = None
        self.audio = None  # an AudioRecorder when [audio] device is not "off"
        self.signal_name: str | None = None
        self.disk_low: str | None = None
        self.beats_dropped = 0
        # recent beats as (host_ns, clock bound ns): each take's clock bound and the live
        # LED sync check both read them
        self.recent_beats: deque = deque(maxlen=4096)
        self._lock_waived = False  # lock_timeout_s ran out: record with the bound as it is
        self._unlocked_since: float | None = None
        self._deadline = None
        self._last_disk_check = 0.0
        self._printer: StatusPrinter | None = None
        self.tempo_spm = 0
        self._rejected_at_start = 0  # link's rejected beats when the current take began
        self._config_changed = ""  # a forced resume's camera changes, for its event
        self.trigger_fps: int | None = None  # the frame trigger's rate (triggered cameras)
        self.plan: list = []
        self.t0_ns = time.monotonic_ns()  # the scene clock of prompted virtual cameras
        self._take_start_ns: dict[str, int] = {}
        self.audio_offsets: list[np.ndarray] = []  # click - beat (ns) of every take's check
        self.segment = 0  # the writer segment this run appends (names its video files)

    # --- queue helpers (any thread) ----------------------------------------------------------
    def data(self, name: str, *args) -> bool:
        """Queue a data op without waiting; False when it was dropped (queue full)."""
        try:
            self.q.put_nowait((name, args))
            return True
        except queue.Full:
            return False

    def soon(self, name: str, *args) -> None:
        """Queue a small record (drop, event) from a capture or link thread: never waits;
        when the queue is full it goes to the writer's backlog instead of being lost."""
        try:
            self.q.put_nowait((name, args))
        except queue.Full:
            self.writer_thread.backlog.append((name, args))

    def control(self, name: str, *args) -> None:
        """Queue an op that must not be lost (waits for room)."""
        while True:
            try:
                self.q.put((name, args), timeout=1.0)
                return
            except queue.Full:
                log.warning("event=writer-queue-full op=%s waiting=1", name)
                if self.writer_thread.error is not None or not self.writer_thread.is_alive():
                    return

    def event(self, kind: str, message: str, host_ns: int | None = None, wait: bool = True) -> None:
        """Log and record a session event (``wait=False`` from capture and link threads)."""
        host_ns = time.monotonic_ns() if host_ns is None else int(host_ns)
        log.info("event=%s %s", kind, message)
        (self.control if wait else self.soon)("add_event", host_ns, kind, message)

    # --- metronome callbacks (link threads) --------------------------------------------------
    def _on_beat(self, beat: Beat) -> None:
        self.board.beats += 1
        if self.console is not None:
            self.console.beat(beat.host_ns)
        self.recent_beats.append((int(beat.host_ns), beat.bound_ns))
        if not self.data(
            "append_beats",
            [beat.n],  # the device's beat number (docs/raw-session-format.md)
            [beat.device_us],
            [beat.device_us_unwrapped],
            [beat.host_ns],
        ):
            self.beats_dropped += 1  # recorded as one event at the end: never block here
            if self.beats_dropped == 1:
                log.warning("event=beats-dropped reason=writer-queue-full")
        try:
            self.beats.put_nowait(beat)
        except queue.Full:
            try:
                self.beats.get_nowait()
                self.beats.put_nowait(beat)
            except (queue.Empty, queue.Full):
                pass

    def _on_sync(self, s) -> None:
        self.data(
            "append_sync_samples", [s.host_send_ns], [s.host_recv_ns], [s.device_us_unwrapped]
        )

    def _on_link_event(self, kind: str, host_ns: int, message: str) -> None:
        self.soon("add_event", host_ns, kind, message)
        if kind == "frame-trigger":  # a new train after a reconnect
            self._announce_trigger()

    def trigger_schedule(self) -> tuple | None:
        """The frame trigger as host instants (the virtual metronome's truth, else through
        the clock map): what sim cameras on external trigger expose on."""
        link = self.link
        if link is None or link.frame_train is None:
            return None
        if self.sim is not None:
            return self.sim.trigger_schedule()
        from visemecap.rig.genlock import host_schedule

        return host_schedule(link.frame_train, link.clock.fit)

    def trigger_input(self, cam: CameraThread):
        """A sim: camera's trigger input: a queue holding the current schedule, and each new
        one (a new queue per capture process)."""
        import multiprocessing as mp

        cam.trigger_queue = mp.get_context("spawn").Queue()
        schedule = self.trigger_schedule()
        if schedule is not None:
            cam.trigger_queue.put(schedule)
        return cam.trigger_queue

    def _announce_trigger(self) -> None:
        schedule = self.trigger_schedule()
        for c in self.cameras:
            if c.trigger_queue is not None and schedule is not None:
                c.trigger_queue.put(schedule)

    # --- Session protocol for rig.takes ------------------------------------------------------
    def next_beat(self, timeout_s: float) -> Beat | None:
        try:
            return self.beats.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def drain_beats(self) -> None:
        while True:
            try:
                self.beats.get_nowait()
            except queue.Empty:
                return

    def problem(self) -> Problem | None:
        self._refresh_board()
        if self.signal_name:
            return Problem(f"interrupted by {self.signal_name}", fatal=True, exit_code=0)
        if self.writer_thread.error is not None:
            return Problem(
                f"writing {self.opts.out} failed: {self.writer_thread.error}",
                fatal=True,
                exit_code=1,
            )
        if self._deadline is not None and time.monotonic() >= self._deadline:
            return Problem(f"session duration of {self.opts.duration_s:g} s reached", fatal=True)
        now = time.monotonic()
        if now - self._last_disk_check >= 0.5:
            self._last_disk_check = now
            free_mb = self.board.free_mb()
            if free_mb < self.cfg.recording.min_free_mb:
                self.disk_low = (
                    f"disk low: {free_mb:.1f} MB free on {self.board.disk_path}, "
                    f"below recording.min_free_mb = {self.cfg.recording.min_free_mb:g}"
                    f"; stopped before the disk fills. Free space or record elsewhere"
                )
        if self.disk_low:
            return Problem(self.disk_low, fatal=True, exit_code=1)
        if self.link is None or not self.link.connected:
            return Problem("metronome unplugged or not answering")
        for c in self.cameras:
            if not c.is_alive():
                return Problem(
                    f"camera {c.cfg.name}: its capture thread died "
                    f"({c.status.problem or 'see the log'})",
                    fatal=True,
                    exit_code=1,
                )
            if c.worker is None or c.status.problem.startswith(("lost", "ended", "cannot")):
                return Problem(f"camera {c.cfg.name}: {c.status.problem or 'not running'}")
            if c.status.problem:
                return Problem(f"camera {c.cfg.name}: {c.status.problem}")
        return None

    def devices_ready(self) -> bool:
        """Metronome locked and every camera streaming steadily: at least half its nominal
        rate arrived over the last second (a camera that just opened may still lag)."""
        return (
            self.link is not None
            and self._clock_ready()
            and all(
                c.worker is not None
                and not c.status.problem
                and c.status.arrived_within(1.0) >= max(2, 0.5 * c.nominal_fps)
                for c in self.cameras
            )
        )

    def _clock_ready(self) -> bool:
        """Locked; or not locked for lock_timeout_s in a row (then takes go on, each with
        the bound it had, until the lock is back: an unattended session does not stall)."""
        link, m = self.link, self.cfg.metronome
        if link.locked:
            self._unlocked_since, self._lock_waived = None, False
            return True
        if self._lock_waived:
            return link.synced
        now = time.monotonic()
        if self._unlocked_since is None:
            self._unlocked_since = now
        elif now - self._unlocked_since > m.lock_timeout_s and link.synced:
            self._lock_waived = True
            self.event(
                "clock-not-locked",
                f"not locked for {m.lock_timeout_s:g} s: the beat clock's error bound over a "
                f"take is {link.clock.bound_ns() / 1e6:.2f} ms (lock needs {m.lock_bound_ms:g} "
                "ms, metronome.lock_bound_ms): recording anyway, each take stores its bound",
                wait=False,
            )
            return True
        return False

    def camera_back(self, cam: CameraThread) -> None:
        self.event("camera-ready", f"{cam.cfg.name}: {cam.cfg.uri}", wait=False)

    def begin_take(self, take: TakeStart) -> None:
        log.info(
            "event=take-begin take_id=%s item=%s repetition=%d kind=%s start_ns=%d supersedes=%s",
            take.take_id,
            take.item,
            take.repetition,
            take.kind,
            take.start_ns,
            take.supersedes or "-",
        )
        self.control("begin_take", take)
        self._take_start_ns[take.take_id] = int(take.start_ns)
        self._rejected_at_start = self._beats_rejected()
        self._tell_prompted(take)

    # --- prompted virtual cameras (sources with on_prompt, e.g. sim:prompted) ----------------
    def prompt_options(self, cam: CameraThread) -> dict:
        """Capture-worker options of a source that can be told what is prompted: one scene
        clock for all cameras, the plan (so the scene simulates it at open), a queue for the
        takes, and (first such camera) where the scene writes its truth."""
        import multiprocessing as mp

        cam.prompts = mp.get_context("spawn").Queue()
        period = 60.0 / self.tempo_spm
        first = next(c for c in self.cameras if c.prompted) is cam
        return {
            "t0_ns": self.t0_ns,
            "prompts": cam.prompts,
            "plan": [
                (
                    e.kind,
                    e.item,
                    e.sequence,
                    e.speed_spm,
                    e.repetition,
                    self.cfg.takes.beats_for(e.kind) * period,
                )
                for e in self.plan
            ],
            "scene_truth": f"{self.opts.out}.scene-truth" if first else None,
        }

    def _tell_prompted(self, take: TakeStart) -> None:
        """Tell prompted sources (cameras, the virtual microphone) the take's window: from its
        first beat to its last, on the virtual metronome's own beat times when it is one (its
        LED and click are the device's)."""
        speaks = self.audio is not None and hasattr(self.audio.source, "on_prompt")
        if not speaks and not any(c.prompts is not None for c in self.cameras):
            return
        period = 60e9 / self.tempo_spm
        start = float(take.start_ns)
        truth = self.sim.truth[-1] if self.sim is not None and self.sim.truth else None
        if truth is not None:
            period = round(60e6 / self.sim.tempo_spm) * 1e3 / (1 + self.sim.ppm * 1e-6)
            start = truth.host_ns + round((take.start_ns - truth.host_ns) / period) * period
        end = start + self.cfg.takes.beats_for(take.kind) * period
        fields = {
            k: getattr(take, k)
            for k in ("take_id", "kind", "item", "sequence", "repetition", "speed_spm")
        }
        if self.audio is not None and hasattr(self.audio.source, "on_prompt"):
            self.audio.source.on_prompt(fields, int(start), int(end), period)
        for c in self.cameras:  # plain values: unpickling a TakeStart would import h5py there
            if c.prompts is not None:
                c.prompts.put((fields, int(start), int(end), period))

    def _beats_rejected(self) -> int:
        return 0 if self.link is None else self.link.sequence.rejected_total

    def end_take(
        self, take_id: str, status: str, end_ns: int, reason: str = "", beats=None
    ) -> None:
        log.info(
            "event=take-end take_id=%s status=%s end_ns=%d reason=%r",
            take_id,
            status,
            end_ns,
            reason,
        )
        # the worst beat-clock bound over the take's beats (inf: a beat had no bounded fit)
        start_ns = self._take_start_ns.get(take_id, end_ns)
        bounds = [b for h, b in list(self.recent_beats) if start_ns <= h <= end_ns]
        if beats is not None:  # the beat lines the link rejected while the take ran
            beats = replace(beats, rejected=self._beats_rejected() - self._rejected_at_start)
            if beats.missing or beats.rejected:
                self.event(
                    "take-beat-gaps",
                    f"take_id={take_id} missing={' '.join(map(str, beats.missing)) or '-'} "
                    f"rejected={beats.rejected}",
                )
        self.control(
            "end_take", take_id, status, int(end_ns), reason, max(bounds, default=None), beats
        )
        for c in self.cameras:  # each take's frames end a video file
            if c.video is not None:
                c.video_cuts.append(int(end_ns))
        if status == "complete":
            self.sync_check(take_id, start_ns, int(end_ns))
            self.click_check(take_id, start_ns, int(end_ns))

    def click_check(self, take_id: str, start_ns: int, end_ns: int) -> None:
        """Find the metronome's clicks in the take's sound and store their offset from the
        mapped beats (``/audio/click_checks``); a take without clicks gets a
        ``clicks-missing`` event."""
        if self.audio is None:
            return
        window_ms = self.cfg.audio.click_window_ms
        self.audio.wait_until(end_ns + int(2 * window_ms * 1e6), timeout_s=1.0)
        beats = np.array([h for h, _ in list(self.recent_beats) if start_ns <= h <= end_ns])
        res = self.audio.check_clicks(beats.astype(np.int64), window_ms)
        if res is None or not res.ok:
            self.event(
                "clicks-missing",
                f"{take_id}: {res.describe() if res else 'no sound yet'} (is the metronome's "
                "click audible at the microphone?)",
            )
            return
        self.control(
            "add_click_check", take_id, len(beats), res.n_clicks, res.median_ns, res.max_abs_ns
        )
        self.audio_offsets.append(res.offsets_ns)
        log.info("event=click-check take_id=%s %s", take_id, res.describe())

    def sync_session(self) -> None:
        """At the end: each camera's latency from the onsets of all its takes together (a
        take has a handful of beats; the session has many), stored last, so it is the one
        the toolkit uses."""
        for c in self.cameras:
            if not c.sync_diffs:
                continue
            diffs = np.concatenate(c.sync_diffs)
            lat = float(np.median(diffs))
            spread = float(1.4826 * np.median(np.abs(diffs - lat)))
            self.control("set_sync_offsets", c.cfg.name, lat, spread)
            self.event(
                "sync-session",
                f"{c.cfg.name}: latency {lat / 1e6:+.3f} ms, spread {spread / 1e6:.3f} ms over "
                f"{len(diffs)} LED onsets in {len(c.sync_diffs)} takes",
            )

    def sync_check(self, take_id: str, start_ns: int, end_ns: int) -> None:
        """The LED-onset sync check of every camera over one take (and half a beat either
        side): a good one is stored (``set_sync_offsets``), one without enough LED onsets is
        flagged with a ``sync-missing`` event naming the take, never silently skipped."""
        from visemecap.rig.sync_check import sync_offset

        margin = int(30e9 / max(self.tempo_spm, 1))
        lo, hi = start_ns - margin, end_ns + margin
        beats = np.array([h for h, _ in list(self.recent_beats) if lo <= h <= hi], np.int64)
        for c in self.cameras:
            if c.tracking is None or c.tracking.led_roi is None or c.replay:
                continue  # no LED in view, or a replay's LED (lit by another session's beats)
            trace = np.array([x for x in list(c.led_trace) if lo <= x[0] <= hi]).reshape(-1, 2)
            res = sync_offset(
                c.cfg.name,
                trace[:, 0].astype(np.int64),
                trace[:, 1],
                beats,
                exposure_s=c.exposure_s,
            )
            # onsets scattered by more than half a frame are not one latency (frames lost
            # around the flashes, a reflection flickering): not a measurement
            half_frame_ns = 0.5e9 / max(c.nominal_fps, 1.0)
            if res.ok and res.spread_ns <= half_frame_ns:
                self.control(
                    "set_sync_offsets", c.cfg.name, float(res.latency_ns), float(res.spread_ns)
                )
                c.sync_diffs.append(res.residuals_ns + res.latency_ns)
                log.info("event=sync-check take_id=%s %s", take_id, res.describe())
            else:
                why = (
                    "is the LED in view and lit?"
                    if not res.ok
                    else f"spread over half a frame ({half_frame_ns / 1e6:.1f} ms)"
                )
                self.event(
                    "sync-missing",
                    f"{take_id}: {res.describe()}, {res.n_onsets} LED onsets: latency not "
                    f"measured for this take ({why})",
                )

    def frames_through(self, host_ns: int, timeout_s: float) -> None:
        """Wait until every camera has queued its frames, and the microphone its samples, up
        to ``host_ns`` (so the end marker follows them into the file)."""
        deadline = time.monotonic() + timeout_s
        if self.audio is not None and not self.audio.wait_until(host_ns, timeout_s):
            log.warning("event=audio-lagging behind_s=%.1f", timeout_s)
        for c in self.cameras:
            while (
                c.worker is not None
                and c.enqueued_through_ns < host_ns
                and time.monotonic() < deadline
            ):
                c.flush_soon.set()
                time.sleep(0.01)
            if c.worker is not None and c.enqueued_through_ns < host_ns:
                log.warning(
                    "event=camera-lagging camera=%s behind_ms=%.0f",
                    c.cfg.name,
                    (host_ns - c.enqueued_through_ns) / 1e6,
                )

    def progress(self, done: int, total: int, current: str, state: str) -> None:
        self.board.plan_done, self.board.plan_total = done, total
        self.board.current, self.board.state = current, state
        sd_notify(f"STATUS={state} {done}/{total} {current}")

    def cue(self, cue) -> None:
        if self.console is not None:
            self.console.show(cue)

    def say(self, text: str) -> None:
        try:
            print(text, file=self.prompt_out, flush=True)
        except (OSError, ValueError):
            pass
        if self._printer is not None:
            self._printer.forget()

    def _refresh_board(self) -> None:
        b, link = self.board, self.link
        b.queue_fill = self.q.qsize() / self.q.maxsize
        if link is None:
            return
        b.metronome_connected, b.metronome_locked = link.connected, link.locked
        b.bad_lines = link.parser.stats.bad + link.stats.malformed
        fit = link.clock.fit
        if fit is not None:
            b.clock_offset_ms = fit.offset_at_ns(time.monotonic_ns()) / 1e6
            b.drift_ppm, b.clock_spread_us = fit.drift_ppm, fit.spread_ns / 1e3

    # --- setup -------------------------------------------------------------------------------
    def _open_session(self) -> tuple[RawSessionWriter, list, int]:
        # one recorder per file, before reading it: the writer holds this lock until it closes
        lock = SessionLock.acquire(self.opts.out)
        try:
            return self._open_locked_session(lock)
        except BaseException:
            lock.release()
            raise

    def _check_config_change(self, out: Path, configs: dict[int, str | None]) -> None:
        """A resume keeps the session's cameras (rig/config_changes.py); ``--force`` records
        the change (event ``config-changed``) instead of refusing."""
        last = max((k for k, v in configs.items() if v is not None), default=None)
        if last is None:
            return
        now = {c.name: {"uri": c.uri, "trigger": c.trigger} for c in self.cfg.cameras}
        changes = camera_changes(configs[last], now)
        if not changes:
            return
        what = "; ".join(changes)
        if not self.opts.force:
            raise InputError(
                f"{out} was recorded with other cameras (segment {last}): {what}. Resume it "
                "with that config, record a new session, or pass --force to append takes "
                "made with these cameras (the change is stored with the session)"
            )
        self._config_changed = f"since segment {last}: {what}"

    def _open_locked_session(self, lock: SessionLock) -> tuple[RawSessionWriter, list, int]:
        out = Path(self.opts.out)
        rec = self.cfg.recording
        if out.exists():
            with RawSession.open(out) as s:
                existing = list(s.takes)
                meta = s.metadata
                recorded_audio = s.audio
                configs = s.segment_configs()
            a = self.cfg.audio
            if recorded_audio is not None and a.device != "off":
                old = (recorded_audio.samplerate, recorded_audio.channels)
                if old != (a.samplerate, a.channels):
                    raise InputError(
                        f"{out} recorded audio at {old[0]} Hz with {old[1]} channel(s); resume "
                        "it with that [audio] samplerate and channels, or record a new session"
                    )
            speed = self.opts.speed_spm or (
                int(meta.speed_spm) if meta.speed_spm == meta.speed_spm and meta.speed_spm else 100
            )
            if meta.speed_spm == meta.speed_spm and meta.speed_spm and speed != int(meta.speed_spm):
                raise InputError(
                    f"{out} was recorded at {meta.speed_spm:g} spm; resume it at that "
                    f"speed (drop --speed) or record a new session"
                )
            self._check_config_change(out, configs)
            w = RawSessionWriter.resume(
                out,
                flush_interval_s=rec.flush_interval_s,
                fsync=rec.fsync,
                lock=lock,
                rig_config_toml=self.cfg.text,
            )
            log.info("event=session-resumed path=%s takes=%d", out, len(existing))
            return w, existing, speed
        speed = self.opts.speed_spm or 100
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        meta = SessionMetadata(
            session_id=f"{self.opts.speaker}-{stamp}",
            speaker=self.opts.speaker,
            speed_spm=float(speed),
            rig_config_toml=self.cfg.text,
            software_version=__version__,
            simulated=self.cfg.simulated or self.cfg.metronome.port == "sim",
        )
        w = RawSessionWriter.create(
            out, meta, flush_interval_s=rec.flush_interval_s, fsync=rec.fsync, lock=lock
        )
        log.info("event=session-created path=%s session_id=%s", out, meta.session_id)
        return w, [], speed

    def _open_metronome(self) -> None:
        """Open the link, set the tempo and (with triggered cameras) the frame trigger."""
        m = self.cfg.metronome
        port = m.port
        if port == "sim":
            self._simdir = virtual_metronome_folder()
            self.sim = start_virtual_metronome(m.sim, os.path.join(self._simdir.name, "metronome"))
            port = self.sim.port
        t = self.cfg.takes
        longest = t.count_in_beats + max(t.vcv_beats, t.static_beats, t.word_beats)
        clock = ClockMap(
            lock_bound_ns=m.lock_bound_ms * 1e6, lock_horizon_s=longest * 60.0 / self.tempo_spm
        )
        self.link = MetronomeLink(
            port,
            baudrate=m.baudrate,
            transport=m.transport,
            clock=clock,
            on_beat=self._on_beat,
            on_sync=self._on_sync,
            on_event=self._on_link_event,
            hello_timeout_s=m.hello_timeout_s,
            sync_interval_s=m.sync_interval_s,
        )
        info = self.link.open()
        caps = " ".join(sorted(self.link.capabilities)) or "none"
        self.event(
            "metronome-connected", f"port={m.port} firmware={info.firmware} extensions={caps}"
        )
        self.link.set_tempo(self.tempo_spm)
        if self.trigger_fps:
            train = self.link.set_frames(self.trigger_fps)
            self.event("frame-trigger", f"fps={train.fps} anchor_us={train.anchor_us}")

    def _start_metronome(self) -> None:
        """Wait for the clock lock (or its timeout), then start the beats."""
        m, clock = self.cfg.metronome, self.link.clock
        deadline = time.monotonic() + m.lock_timeout_s
        while not self.link.locked:
            if self.link.problem:
                raise DeviceError(self.link.problem)
            if time.monotonic() > deadline:
                if not self.link.synced:
                    raise DeviceError(
                        f"metronome on {m.port}: no clock fit within "
                        f"{m.lock_timeout_s:g} s (TIME round trips lost)"
                    )
                self._lock_waived = True
                self.event(
                    "clock-not-locked",
                    f"after {m.lock_timeout_s:g} s the beat clock's error bound over a take is "
                    f"{self.link.clock.bound_ns() / 1e6:.2f} ms (lock needs "
                    f"{m.lock_bound_ms:g} ms, metronome.lock_bound_ms): recording anyway, each "
                    "take stores its bound; the round trips are stored for an offline refit",
                )
                break
            time.sleep(0.05)
        self.event(
            "clock-locked" if self.link.locked else "clock-bound",
            f"after {time.monotonic() - deadline + m.lock_timeout_s:.1f} s: bound "
            f"{self.link.clock.bound_ns() / 1e3:.0f} us over {clock.lock_horizon_s:.1f} s, "
            f"{self.link.transport.describe()}",
        )
        self.link.start()

    def _start_audio(self) -> None:
        """Open the microphone ``[audio]`` names (nothing when its device is "off")."""
        a = self.cfg.audio
        if a.device == "off":
            return
        from visemecap.rig.audio.recorder import AudioRecorder
        from visemecap.rig.audio.source import open_audio

        source = open_audio(a, beat_times_ns=self._true_beats_ns)
        self.control("add_audio", a.device, a.samplerate, a.channels, source.stamp_kind)
        self.audio = AudioRecorder(source, lambda *block: self.data("append_audio", *block))
        self.audio.start()
        self.event("audio-started", source.description)

    def _true_beats_ns(self) -> list[int]:
        """The virtual metronome's recent and next true beat times (its click), host ns."""
        return [] if self.sim is None else self.sim.beat_host_times()

    def _stop_audio(self) -> None:
        a = self.audio
        if a is None:
            return
        try:
            a.stop()
        except Exception as exc:
            log.warning("event=audio-stop-failed error=%r", str(exc))
        if a.dropped_blocks or a.overflows:
            self.event(
                "audio-dropped",
                f"{a.dropped_blocks} audio blocks not written, {a.overflows} overruns of the "
                "sound card's buffer",
            )
        if self.audio_offsets:
            d = np.concatenate(self.audio_offsets)
            self.event(
                "clicks-session",
                f"click - beat offset median {np.median(d) / 1e6:+.3f} ms, max |offset| "
                f"{np.max(np.abs(d)) / 1e6:.3f} ms over {len(d)} clicks in "
                f"{len(self.audio_offsets)} takes",
            )

    def _install_signals(self) -> dict:
        def handler(signum, _frame):
            self.signal_name = signal.Signals(signum).name
            log.info("event=signal signal=%s", self.signal_name)

        old = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, handler)
        return old

    # --- run ---------------------------------------------------------------------------------
    def run(self) -> int:
        from visemecap.rig.ring import session_priority

        if not any(is_live(c) for c in self.cfg.cameras):
            return self._run()
        # live cameras' workers and threads raise their own priority; with Linux autogroups
        # that only counts if the session's group is raised too (restored at the end)
        with session_priority():
            return self._run()

    def _run(self) -> int:
        writer, existing, speed = self._open_session()
        self.segment = writer.segment
        old_signals = self._install_signals()
        self.tempo_spm = int(speed)
        self.writer_thread = WriterThread(
            writer, self.q, live=any(is_live(c) for c in self.cfg.cameras)
        )
        self.writer_thread.start()
        if self._config_changed:
            self.event("config-changed", f"resumed with --force, cameras {self._config_changed}")
        code = 0
        try:
            free_mb = self.board.free_mb()
            if free_mb < self.cfg.recording.min_free_mb:
                raise Stop(
                    f"disk low before starting: {free_mb:.1f} MB free on "
                    f"{self.board.disk_path} < recording.min_free_mb = "
                    f"{self.cfg.recording.min_free_mb:g}",
                    exit_code=1,
                )
            plan = self.plan = build_plan(
                _corpus(),
                self.opts.plan,
                self.tempo_spm,
                self.opts.reps,
                self.opts.items,
                self.cfg.takes.order,
                self.cfg.takes.seed,
            )
            self.event(
                "plan",
                f"plan={self.opts.plan} reps={self.opts.reps} items={self.opts.items} "
                f"order={self.cfg.takes.order} seed={self.cfg.takes.seed} entries={len(plan)}",
            )
            for cfg in self.cfg.cameras:
                cam = CameraThread(self, cfg)
                w, h, fps = cam.prepare()
                self.control(
                    "add_camera",
                    cfg.name,
                    cfg.uri,
                    w,
                    h,
                    fps,
                    cam.marker_names,
                    cfg.store_every > 0,
                )
                if cam.tracking is not None:  # what retracking from the video repeats
                    from visemecap.rig.tracking.pipeline import tracking_config_to_json

                    self.control(
                        "add_tracking_config", cfg.name, tracking_config_to_json(cam.tracking)
                    )
                self.cameras.append(cam)
                self.board.cameras[cfg.name] = cam.status
                if self.console is not None:
                    self.console.add_camera(cfg.name, w, h, cam.marker_names)
            from visemecap.rig.genlock import trigger_rate

            self.trigger_fps = trigger_rate(
                self.cfg.path, [(c.cfg.name, c.cfg.trigger, c.nominal_fps) for c in self.cameras]
            )
            self._open_metronome()  # before the cameras: triggered ones need its pulses
            self._start_audio()
            # replays start together, once every capture process has had time to spawn
            self.replay_start_ns = time.monotonic_ns() + 1_500_000_000
            for cam in self.cameras:  # camera workers start while the metronome locks
                cam.start()
            self._start_metronome()
            if self.opts.duration_s:
                self._deadline = time.monotonic() + self.opts.duration_s
            if not self.opts.quiet:
                self._printer = StatusPrinter(
                    self.board, self.status_out, self.cfg.recording.status_interval_s
                )
                self._printer.start()
            sd_notify("READY=1")
            operator = Operator(self.operator_in) if self.operator_in else None
            if self.console is not None:
                operator = operator or Operator(None)
                self.console.board, self.console.tempo_spm = self.board, self.tempo_spm
                self.console.on_control = operator.push
            visemes = _corpus().visemes
            outcome = TakeProtocol(
                self,
                self.cfg.takes,
                operator,
                self.opts.no_prompt,
                is_vowel=lambda v: v in visemes and visemes[v].is_vowel,
            ).run(plan, existing)
            self.board.state = outcome
            self.say(
                "plan finished"
                if outcome == "finished"
                else "quit: resume this session with the same command to record what is missing"
            )
            log.info("event=session-end outcome=%s", outcome)
        except Stop as exc:
            code = exc.exit_code
            self.say(f"stopped: {exc.reason}")
            log.info("event=session-stopped reason=%r exit=%d", exc.reason, code)
            if code and self.writer_thread.error is None:  # a writer failure: told below
                print(f"rig record: {exc.reason}", file=self.status_out, flush=True)
        finally:
            sd_notify("STOPPING=1")
            if self.console is not None:
                ended = self.board.state in ("finished", "quit")
                self.console.end(self.board.state if ended else "stopped")
            self._shutdown()
            for sig, h in old_signals.items():
                signal.signal(sig, h)
        if self.writer_thread.error is not None:
            print(
                f"rig record: writing {self.opts.out} failed: {self.writer_thread.error}. "
                f"{_after_write_failure(self.opts.out)}",
                file=self.status_out,
                flush=True,
            )
            return 1
        return code

    def _shutdown(self) -> None:
        if self._printer is not None:
            self._printer.stop()
            self._printer.draw()
        if self.link is not None:
            try:
                self.link.close()
            except Exception as exc:
                log.warning("event=metronome-close-failed error=%r", str(exc))
            st, ls = self.link.parser.stats, self.link.stats  # final: the link is closed
            self.event(
                "metronome-stats",
                " ".join(f"{k}={v}" for k, v in st.as_dict().items())
                + f" malformed={ls.malformed} timeouts={ls.timeouts} "
                f"reconnects={ls.reconnects} "
                + " ".join(f"{k}={v}" for k, v in ls.beat_counts().items())
                + f" check={self.link.check.name}",
            )
        if self.sim is not None:
            self.sim.close()
            self._simdir.cleanup()
        self.stopping.set()
        for c in self.cameras:
            if c.is_alive():
                c.join(timeout=10)
            else:
                c.close_worker()
                c.stop_video()
        self._stop_audio()
        if self.beats_dropped:
            self.event("beats-dropped", f"{self.beats_dropped} beats not written in total")
        self.sync_session()
        self.q.put(_SENTINEL)
        self.writer_thread.join()


def _after_write_failure(out) -> str:
    """What the operator can rely on after the writer failed: the file reads as it is, or
    needs `rig repair` (HDF5 recorded an end of file the failed write never reached)."""
    try:
        with RawSession.open(out) as s:
            done = sum(t.status == "complete" for t in s.takes)
        return f"The file reads; its {done} complete take(s) are intact."
    except InputError:
        return (
            f"Takes finished before that are on disk, but the file needs repair: run "
            f"`rig repair {out} --out REPAIRED.h5` (on a disk with room) for a readable copy."
        )


def _corpus():
    from visemecap.corpus import load_corpus

    return load_corpus()

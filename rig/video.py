"""Lossless video of every camera's frames, encoded off the capture path (PyAV, FFmpeg).

Each camera that keeps video has its own encoder *process* (:class:`VideoRecorder`): the
camera thread copies a frame into a shared-memory ring (:class:`visemecap.rig.ring.FrameRing`)
and sends a small message; the encoder process compresses it into the current file. The ring
is bounded: when the encoder falls ``n_slots`` frames behind, :meth:`VideoRecorder.offer`
returns False at once (the caller counts the frame as missing from the video) and never waits,
so encoding cannot hold up capture or tracking.

Files are cut where the recorder asks (the daemon: at each take's end, and whenever a camera's
capture worker starts, i.e. its tracker starts afresh). A file is written as ``NAME.part`` and
renamed to ``NAME`` when it is complete (trailer written, optionally fsynced): after a crash
the finished files are whole and playable, and the one being written is recognisable by its
``.part`` suffix (readable up to the last packet that reached the disk).

Codecs (:data:`CODECS`): ``ffv1`` (FFV1 level 3 in Matroska, the archival standard; ~4 ms per
512 x 384 frame on one core here) and ``ffvhuff`` (FFmpeg's HuffYUV variant in NUT, ~5x
cheaper, ~15 % larger). Both are lossless for 8-bit grey frames: decoding gives back the exact
pixels, which is what makes offline re-tracking repeat the live tracking.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from visemecap.errors import DeviceError, InputError
from visemecap.rig.ring import FrameRing

log = logging.getLogger(__name__)

PART = ".part"

#: nice value of the encoder processes (see :data:`visemecap.rig.ring.CAPTURE_NICE`)
ENCODER_NICE = -5


@dataclass(frozen=True)
class Codec:
    """A lossless codec and its container.

    Attributes
    ----------
    name : str
        The rig config's ``video`` value.
    encoder : str
        FFmpeg encoder name.
    suffix : str
        File name suffix (the container).
    options : dict
        FFmpeg encoder options.
    """

    name: str
    encoder: str
    suffix: str
    options: dict


CODECS = {
    "ffv1": Codec("ffv1", "ffv1", ".mkv", {"level": "3", "slicecrc": "1"}),
    "ffvhuff": Codec("ffvhuff", "ffvhuff", ".nut", {}),
}


def codec(name: str) -> Codec:
    """The :class:`Codec` named ``name``; InputError listing the known ones."""
    try:
        return CODECS[name]
    except KeyError:
        raise InputError(
            f"video codec {name!r} is unknown; use one of {', '.join(CODECS)} (or off)"
        ) from None


class VideoFileWriter:
    """One video file being written (``path + '.part'`` until :meth:`close`).

    Parameters
    ----------
    path : Path
        The finished file's name.
    codec : Codec
    width, height : int
        Frame size, px.
    fps : float
        Nominal frame rate (the stream's time base; frame times are in the session's table).
    fsync : bool
        fsync the file before renaming it into place.
    """

    def __init__(self, path: Path, codec: Codec, width: int, height: int, fps: float, fsync=True):
        import av

        self.path = Path(path)
        self.part = self.path.with_name(self.path.name + PART)
        self.fsync = fsync
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._c = av.open(str(self.part), "w", format=_format(codec))
        rate = Fraction(fps).limit_denominator(1001)
        self._s = self._c.add_stream(codec.encoder, rate=rate, options=dict(codec.options))
        self._s.width, self._s.height, self._s.pix_fmt = int(width), int(height), "gray"
        self._s.thread_count = 1  # one process per camera is the parallelism
        self._s.codec_context.time_base = 1 / rate
        self.n_frames = 0
        self._size = (int(height), int(width))
        # one frame, refilled: a new frame per image costs a fresh buffer (page faults) on
        # top of the copy
        self._frame = av.VideoFrame(int(width), int(height), "gray")

    def write(self, image: np.ndarray) -> None:
        """Encode one ``(height, width)`` uint8 frame."""
        if image.shape != self._size or image.dtype != np.uint8:
            raise ValueError(
                f"frame of shape {image.shape} {image.dtype}, expected {self._size} uint8"
            )
        frame = self._frame
        frame.make_writable()  # a new buffer only if the encoder still holds the last one
        plane = frame.planes[0]
        rows = np.frombuffer(plane, np.uint8).reshape(self._size[0], plane.line_size)
        rows[:, : self._size[1]] = image
        frame.pts = self.n_frames
        for packet in self._s.encode(frame):
            self._c.mux(packet)
        self.n_frames += 1

    def close(self) -> Path | None:
        """Flush the encoder, write the trailer, rename the file into place; its path (None:
        no frame was written, and no file is left)."""
        for packet in self._s.encode():
            self._c.mux(packet)
        self._c.close()
        if self.n_frames == 0:
            self.part.unlink(missing_ok=True)
            return None
        if self.fsync:
            fd = os.open(self.part, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(self.part, self.path)
        return self.path


def _format(c: Codec) -> str:
    return {".mkv": "matroska", ".nut": "nut"}[c.suffix]


def read_video(path: Path) -> Iterator[np.ndarray]:
    """The frames of a video file as ``(height, width)`` uint8 arrays, in order. A
    half-written file (``.part``) gives the frames that reached the disk, maybe none.

    Raises
    ------
    InputError
        The file is missing or not a video FFmpeg can read.
    """
    import av

    half_written = str(path).endswith(PART)
    try:
        container = av.open(str(path))
    except (OSError, av.FFmpegError) as exc:
        if half_written and Path(path).exists():
            return  # killed before its first packets reached the disk: no frame to give
        raise InputError(f"{path}: cannot read the video: {exc}") from None
    with container:
        try:
            for frame in container.decode(video=0):
                yield frame.to_ndarray(format="gray")
        except av.FFmpegError as exc:
            if not half_written:
                raise InputError(f"{path}: the video is damaged: {exc}") from None
            # a half-written file ends where the disk stopped: what came before is good


def _encoder_main(codec_name, width, height, fps, ring_args, inbox, outbox, fsync):
    """Encoder loop in its own process: ``open`` / ``frame`` / ``close`` / ``stop``."""
    import av  # noqa: F401  (loaded before "ready": the first file opens at once)

    from visemecap.rig.ring import set_priority

    # behind the frame path of live cameras (the threads that take their frames, from one of
    # which this process inherits its priority): its ring gives it a second to catch up
    set_priority(max(ENCODER_NICE, os.getpriority(os.PRIO_PROCESS, 0)))  # never higher
    ring = FrameRing(*ring_args)
    outbox.send(("ready",))
    c = CODECS[codec_name]
    current: VideoFileWriter | None = None
    failed = False
    try:
        while True:
            msg = inbox.recv()
            kind = msg[0]
            if kind == "frame":
                slot = msg[1]
                if not failed and current is not None:
                    try:
                        current.write(ring.images[slot])
                    except Exception as exc:  # disk full, codec error: say so, keep draining
                        failed = True
                        outbox.send(("failed", str(current.path), repr(exc)))
                ring.released[0] += 1
            elif kind == "open":
                if not failed:
                    try:
                        current = VideoFileWriter(Path(msg[1]), c, width, height, fps, fsync)
                    except Exception as exc:
                        failed = True
                        outbox.send(("failed", msg[1], repr(exc)))
            elif kind in ("close", "stop"):
                if current is not None and not failed:
                    try:
                        n = current.n_frames
                        current.close()
                        outbox.send(("closed", str(current.path), n))
                    except Exception as exc:
                        failed = True
                        outbox.send(("failed", str(current.path), repr(exc)))
                current = None
                if kind == "stop":
                    break
    except (EOFError, KeyboardInterrupt):
        pass  # the daemon is gone: leave the .part file as it is (recognisable)
    finally:
        ring.close()


class VideoRecorder:
    """A camera's video encoder process and the ring that feeds it (see the module docstring).

    Parameters
    ----------
    camera : str
        Camera name (for messages).
    codec_name : str
        A key of :data:`CODECS`.
    width, height : int
        Frame size, px.
    fps : float
        Nominal frame rate, Hz.
    n_slots : int
        Frames the encoder may fall behind before frames are left out of the video.
    fsync : bool
        fsync each finished file.
    """

    def __init__(self, camera, codec_name, width, height, fps, n_slots=256, fsync=True):
        self.camera = camera
        self.codec = codec(codec_name)
        self.width, self.height, self.fps = int(width), int(height), float(fps)
        self.n_slots, self.fsync = int(n_slots), bool(fsync)
        self._ring: FrameRing | None = None
        self._proc = None
        self._send = self._outbox = None
        self._written = 0
        self.file_open = False
        self.messages: list[tuple] = []  # ("closed", path, n) / ("failed", path, why)

    def start(self, timeout_s: float = 60.0) -> None:
        """Start the encoder process (spawned: the daemon has threads) and wait until it is
        ready. DeviceError if it does not start."""
        ctx = mp.get_context("spawn")
        self._ring = FrameRing(self.n_slots, self.height, self.width, 0)
        enc_in, self._send = ctx.Pipe(duplex=False)  # (receiving end, sending end)
        self._outbox, enc_out = ctx.Pipe(duplex=False)
        ring_args = (self.n_slots, self.height, self.width, 0, self._ring.name)
        self._proc = ctx.Process(
            target=_encoder_main,
            name=f"video-{self.camera}",
            daemon=True,
            args=(
                self.codec.name,
                self.width,
                self.height,
                self.fps,
                ring_args,
                enc_in,
                enc_out,
                self.fsync,
            ),
        )
        self._proc.start()
        enc_in.close()  # so a dead encoder reads as end-of-file here
        enc_out.close()
        ready = self._outbox.poll(timeout_s)
        if not ready or self._outbox.recv() != ("ready",):
            self.stop(timeout_s=1.0)
            raise DeviceError(
                f"camera {self.camera}: the video encoder process did not start within "
                f"{timeout_s:.0f} s"
            )

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def open_file(self, path: Path) -> None:
        """Start a new file (the current one is closed first)."""
        if self._proc is None:
            self.start()
        if self.file_open:
            self.close_file()
        self._send.send(("open", str(path)))
        self.file_open = True

    def offer(self, image: np.ndarray) -> bool:
        """Hand one frame to the encoder without waiting; False when its ring is full (the
        frame is not in the video) or no file is open."""
        ring = self._ring
        if not self.file_open or self._written - int(ring.released[0]) >= ring.n_slots:
            return False
        ring.images[self._written % ring.n_slots] = image
        self._send.send(("frame", self._written % ring.n_slots))
        self._written += 1
        return True

    def close_file(self) -> None:
        """Finish the current file (the encoder renames it into place when done)."""
        if self.file_open:
            self._send.send(("close",))
            self.file_open = False

    def poll(self) -> list[tuple]:
        """Messages from the encoder since the last poll."""
        out = []
        try:
            while self._outbox is not None and self._outbox.poll(0):
                out.append(self._outbox.recv())
        except (EOFError, OSError):
            pass
        self.messages.extend(out)
        return out

    def stop(self, timeout_s: float = 30.0) -> list[tuple]:
        """Finish the current file, let the encoder drain its ring, end it; its last
        messages. A process that does not finish within ``timeout_s`` is terminated (its
        file stays ``.part``)."""
        if self._proc is None:
            return []
        try:
            self._send.send(("stop",))
        except (BrokenPipeError, OSError):
            pass
        self.file_open = False
        deadline = time.monotonic() + timeout_s
        out = []
        while self._proc.is_alive() and time.monotonic() < deadline:
            out += self.poll()
            self._proc.join(0.05)
        if self._proc.is_alive():
            log.warning("event=video-encoder-timeout camera=%s", self.camera)
            self._proc.terminate()
            self._proc.join(1.0)
        out += self.poll()
        self._proc = None
        self._send.close()
        self._outbox.close()
        self._outbox = None
        self._ring.close()
        self._ring = None
        return out


@dataclass(frozen=True)
class EncoderSpeed:
    """How fast this machine encodes one camera's frames.

    Attributes
    ----------
    ms_per_frame : float
        CPU time per frame, ms (median of the rounds).
    frames : int
        Frames encoded per round.
    """

    ms_per_frame: float
    frames: int


def encoder_speed(
    codec_name: str, width: int, height: int, fps: float, frames=None, n_frames: int = 150
) -> EncoderSpeed:
    """Encode ``n_frames`` frames of ``width`` x ``height`` into a temporary file with the
    codec the rig would use and measure the CPU time per frame (three rounds, median).

    ``frames`` : (k, height, width) uint8, optional: real frames to encode (cycled); by default
    a dark frame with sensor noise (sigma 3 grey levels) and bright dots, which compresses like
    a marker camera's frames (noise is what costs a lossless coder its time).
    """
    import tempfile

    c = codec(codec_name)
    if frames is None:
        rng = np.random.default_rng(0)
        frames = (20 + rng.normal(0, 3, (8, height, width))).clip(0, 255).astype(np.uint8)
        yy, xx = np.mgrid[0:height, 0:width]
        for k in range(len(frames)):
            for cx in np.linspace(0.2, 0.8, 6) * width:
                frames[k][(xx - cx - k) ** 2 + (yy - height / 2) ** 2 < 16] = 230
    rounds = []
    with tempfile.TemporaryDirectory(prefix="visemecap-encoder-") as tmp:
        for r in range(3):
            w = VideoFileWriter(Path(tmp) / f"check{r}{c.suffix}", c, width, height, fps, False)
            t0 = time.process_time()
            for k in range(n_frames):
                w.write(frames[k % len(frames)])
            w.close()
            rounds.append((time.process_time() - t0) / n_frames)
    return EncoderSpeed(1e3 * float(np.median(rounds)), n_frames)


def video_file_path(session, camera: str, segment: int, number: int, c: Codec) -> str:
    """Where a camera's video file ``number`` of writer ``segment`` goes, relative to the
    session file's folder: ``<session file name>.video/<camera>/s<segment>-<number><suffix>``."""
    return f"{Path(session).name}.video/{camera}/s{segment:03d}-{number:05d}{c.suffix}"

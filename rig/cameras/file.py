"""``file:`` sources: replay a recorded video as a camera.

URI: ``file:path/to/video.mkv?pace=realtime&fps=300&loop=0``

- ``pace=realtime`` (default) delivers each frame at its time in the video after ``open()``;
  ``pace=fast`` delivers frames as fast as they decode (OpenCV file playback is not paced).
- ``fps`` overrides the container's frame rate (some containers store none or a wrong one).
- ``FrameRecord.index`` is the frame's index in the video; ``host_ns`` is the open time plus
  the frame's time in the video (index / fps, or the container's timestamp
  where the video is not constant-rate), flagged
  ``TIMESTAMP_ESTIMATED`` because no sensor exposure stands behind it.

Reads decode with OpenCV's FFmpeg backend; colour videos are converted to grey.
At the end of the video ``read`` raises :class:`rig.frames.EndOfStream`.
"""

from __future__ import annotations

import os
import time

import cv2

from visemecap.errors import DeviceError, InputError
from visemecap.rig.frames import EndOfStream, FrameFlags, FrameRecord, SourceURI


class FileSource:
    """Replays a video file (see the module docstring)."""

    def __init__(
        self,
        name: str,
        path: str,
        pace: str = "realtime",
        fps: float | None = None,
        start_ns: int | None = None,
    ):
        if pace not in ("realtime", "fast"):
            raise InputError(f"camera '{name}': pace must be 'realtime' or 'fast', got {pace!r}")
        self.name, self.path, self.pace = name, str(path), pace
        if not os.path.isfile(self.path):
            raise InputError(f"camera '{name}': video file {self.path} does not exist")
        cap = cv2.VideoCapture(self.path, cv2.CAP_FFMPEG)
        if not cap.isOpened():
            raise InputError(f"camera '{name}': {self.path} is not a video OpenCV can decode")
        self.width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        container_fps = cap.get(cv2.CAP_PROP_FPS)
        self.n_frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        cap.release()
        self.nominal_fps = float(fps) if fps else float(container_fps or 0.0)
        if self.nominal_fps <= 0:
            raise InputError(
                f"camera '{name}': {self.path} has no frame rate; "
                f"give one: file:{self.path}?fps=300"
            )
        self._fps_given = bool(fps)
        self._start_ns = start_ns
        self._cap = None
        self._index = 0

    def open(self) -> None:
        cap = cv2.VideoCapture(self.path, cv2.CAP_FFMPEG)
        if not cap.isOpened():
            raise DeviceError(f"camera '{self.name}': cannot reopen {self.path}")
        self._cap = cap
        self._index = 0
        self._t0 = self._start_ns if self._start_ns is not None else time.monotonic_ns()

    def read(self, timeout_s: float = 1.0) -> FrameRecord | None:
        if self._cap is None:
            raise DeviceError(f"camera '{self.name}': read() before open()")
        ok, img = self._cap.read()
        if not ok or img is None:
            raise EndOfStream(
                f"camera '{self.name}': end of {self.path} after {self._index} frames"
            )
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        video_ns = self._index * 1e9 / self.nominal_fps
        if not self._fps_given:
            # containers often keep ms timestamps: trust them only where they say the video
            # is not constant-rate (more than rounding away from index / fps)
            pos_ns = self._cap.get(cv2.CAP_PROP_POS_MSEC) * 1e6
            if abs(pos_ns - video_ns) > 1.5e6:
                video_ns = pos_ns
        host_ns = self._t0 + int(round(video_ns))
        if self.pace == "realtime":
            wait = (host_ns - time.monotonic_ns()) * 1e-9
            if wait > 0:
                time.sleep(wait)
        flags = FrameFlags.TIMESTAMP_ESTIMATED
        if img.shape != (self.height, self.width):
            flags |= FrameFlags.CORRUPT
        rec = FrameRecord(self.name, self._index, host_ns, None, int(flags), img)
        self._index += 1
        return rec

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def from_uri(uri: SourceURI, name: str, **options) -> FileSource:
    if not uri.target:
        raise InputError(f"camera '{name}': file: URI needs a path, e.g. file:take.mkv")
    kw = dict(pace=uri.params.get("pace", "realtime"), fps=uri.get_float("fps"))
    unknown = set(uri.params) - set(kw)
    if unknown:
        raise InputError(
            f"camera '{name}': unknown file: parameter(s) {sorted(unknown)}; known: {sorted(kw)}"
        )
    kw.update(options)
    return FileSource(name, uri.target, **kw)

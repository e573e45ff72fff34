"""Writing a video that a web browser plays, through FFmpeg's encoders (PyAV).

The container follows the file name: ``.webm`` VP9 (libvpx, royalty-free, played by every
current browser), ``.mp4`` H.264 (libx264, with the index at the front so playback starts
before the whole file has arrived), ``.mkv`` lossless FFV1 (for analysis, not for browsers).
Browser formats are 4:2:0, so odd frame sizes are padded by one black row or column.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from visemecap.errors import InputError


@dataclass(frozen=True)
class VideoFormat:
    """How one file suffix is written: FFmpeg container and codec, pixel format, options."""

    container: str
    codec: str
    pixel_format: str
    options: tuple[tuple[str, str], ...]
    browser: bool  # plays in a web browser's <video>


FORMATS = {
    ".webm": VideoFormat(
        "webm",
        "libvpx-vp9",
        "yuv420p",
        # constant quality (crf with no bitrate cap), row threads; deadline good = 2-pass-free
        (("crf", "32"), ("b", "0"), ("row-mt", "1"), ("deadline", "good"), ("cpu-used", "4")),
        True,
    ),
    ".mp4": VideoFormat(
        "mp4",
        "libx264",
        "yuv420p",
        (("crf", "20"), ("preset", "medium")),
        True,
    ),
    ".mkv": VideoFormat("matroska", "ffv1", "bgr0", (), False),
}


def video_format(path: Path | str) -> VideoFormat:
    """The format for ``path``'s suffix; InputError naming the choices otherwise."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise InputError(
            f"{path}: cannot tell the video format from {suffix or 'no suffix'!r}; use .webm "
            f"(VP9, plays in browsers), .mp4 (H.264, plays in browsers) or .mkv (lossless FFV1)"
        )
    return FORMATS[suffix]


class VideoEncoder:
    """Frames (BGR uint8, all of one size) in, one video file out.

    Parameters
    ----------
    path : the file to write (its suffix chooses the format, see :data:`FORMATS`); it may be
        a temporary name, then give ``fmt``.
    fps : frames per second of playback (any positive number; kept as an exact fraction).
    size : (width, height) px of the frames given to :meth:`write`.
    fmt : the format, when ``path``'s suffix is not the final one.
    """

    def __init__(
        self, path: Path | str, fps: float, size: tuple[int, int], fmt: VideoFormat | None = None
    ):
        import av

        self.format = fmt or video_format(path)
        self.size = (int(size[0]), int(size[1]))
        # 4:2:0 needs even sizes
        even = self.format.pixel_format.startswith("yuv420")
        self._padded = tuple(s + (s % 2 if even else 0) for s in self.size)
        self._rate = Fraction(fps).limit_denominator(1001)
        opts = {"movflags": "+faststart"} if self.format.container == "mp4" else {}
        self._container = av.open(str(path), mode="w", format=self.format.container, options=opts)
        stream = self._container.add_stream(
            self.format.codec, rate=self._rate, options=dict(self.format.options)
        )
        stream.width, stream.height = self._padded
        stream.pix_fmt = self.format.pixel_format
        self._stream = stream
        self.frames = 0

    def write(self, bgr: np.ndarray) -> None:
        """Append one frame: (height, width, 3) uint8, BGR (OpenCV's order)."""
        import av

        img = np.asarray(bgr, np.uint8)
        if img.shape != (self.size[1], self.size[0], 3):
            raise ValueError(f"frame of shape {img.shape}, expected {self.size[::-1] + (3,)}")
        if self._padded != self.size:
            pad = np.zeros((self._padded[1], self._padded[0], 3), np.uint8)
            pad[: img.shape[0], : img.shape[1]] = img
            img = pad
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="bgr24")
        frame.pts = self.frames
        frame.time_base = 1 / self._rate
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        """Flush the encoder and finish the file (its index, duration)."""
        if self._container is None:
            return
        try:
            for packet in self._stream.encode(None):
                self._container.mux(packet)
        finally:
            self._container.close()
            self._container = None

    def __enter__(self) -> VideoEncoder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

"""``v4l2:`` sources: a V4L2 camera through OpenCV's V4L2 backend.

URI: ``v4l2:/dev/video0?width=512&height=384&fps=300&fourcc=GREY&exposure=20&gain=4&buffers=10``
(the device may also be a udev name such as ``/dev/v4l/by-id/usb-...-video-index0``, or
``v4l2:?serial=ABC123`` picks the one camera whose udev id contains the serial, so a camera
keeps its identity whatever the enumeration order). Options passed to ``open_source``
override the query.

OpenCV does not expose the V4L2 buffer sequence number; ``CAP_PROP_POS_MSEC`` is the driver's
buffer timestamp (``CLOCK_MONOTONIC`` on current drivers), so ``host_ns`` comes from it and
lost frames are inferred from timestamp gaps above ``gap_factor`` frame periods.
The real frame rate differs from the nominal one: the period is tracked from the timestamps.

``buffers`` is how many frames the driver holds for a reader that is late: 1 to 10, the most
OpenCV's V4L2 backend takes (it refuses more with only a message on stderr). The default is
that maximum: 10 frames are 33 ms at 300 fps, and a host that stalls the reader longer loses
frames whatever the rig does.
"""

from __future__ import annotations

import os
import time

import cv2
import numpy as np

from visemecap.errors import DeviceError, InputError
from visemecap.frame_rate import NOMINAL_FPS
from visemecap.rig.frames import FrameFlags, FrameRecord, SourceURI

# if the driver's clock is this far from CLOCK_MONOTONIC it is not monotonic time
_CLOCK_MISMATCH_NS = 5_000_000_000

#: driver buffers OpenCV's V4L2 backend accepts at most (``MAX_V4L_BUFFERS`` in its source)
MAX_BUFFERS = 10
#: driver buffers asked for unless the URI says otherwise: the most there can be
DEFAULT_BUFFERS = MAX_BUFFERS


BY_ID = "/dev/v4l/by-id"


def device_for_serial(serial: str, by_id: str = BY_ID) -> str:
    """The capture node of the camera whose udev id contains ``serial`` (DeviceError unless
    exactly one matches)."""
    try:
        names = sorted(os.listdir(by_id))
    except FileNotFoundError:
        names = []
    hits = [n for n in names if serial in n and n.endswith("video-index0")]
    if len(hits) != 1:
        raise DeviceError(
            f"no single camera with serial {serial!r} in {by_id} "
            f"({'found ' + ', '.join(hits) if hits else 'none found'}); is it plugged in?"
        )
    return os.path.join(by_id, hits[0])


class GapDetector:
    """Infers lost frames from timestamp gaps, tracking the camera's real period.

    Parameters
    ----------
    nominal_fps : float
    gap_factor : float
        A gap longer than this many periods means frames were lost.
    """

    def __init__(self, nominal_fps: float, gap_factor: float = 1.5):
        self.period_ns = 1e9 / nominal_fps
        self.gap_factor = gap_factor
        self.last_ns: int | None = None

    def step(self, host_ns: int) -> int:
        """Number of frames lost just before the frame at ``host_ns`` (0 if none)."""
        if self.last_ns is None:
            self.last_ns = host_ns
            return 0
        dt = host_ns - self.last_ns
        self.last_ns = host_ns
        if dt > self.gap_factor * self.period_ns:
            return max(int(round(dt / self.period_ns)) - 1, 1)
        # slow update of the real period from ordinary intervals
        if dt > 0.5 * self.period_ns:
            self.period_ns += 0.01 * (dt - self.period_ns)
        return 0


class V4L2Source:
    """A camera through OpenCV's V4L2 backend (see the module docstring)."""

    def __init__(
        self,
        name: str,
        device: str,
        width: int = 512,
        height: int = 384,
        fps: float = NOMINAL_FPS,
        fourcc: str = "GREY",
        exposure: float | None = None,
        gain: float | None = None,
        buffers: int = DEFAULT_BUFFERS,
        gap_factor: float = 1.5,
        serial: str | None = None,
        by_id: str = BY_ID,
    ):
        self.name = name
        self.device = device
        self.serial, self.by_id = serial, by_id
        self.width, self.height, self.nominal_fps = int(width), int(height), float(fps)
        self.fourcc = fourcc
        self.exposure, self.gain, self.buffers = exposure, gain, int(buffers)
        if not 1 <= self.buffers <= MAX_BUFFERS:
            raise InputError(
                f"camera '{name}': buffers={self.buffers}; OpenCV's V4L2 backend takes 1 to "
                f"{MAX_BUFFERS} driver buffers (leave it out for {DEFAULT_BUFFERS})"
            )
        self.gap_factor = gap_factor
        self._cap = None
        self._count = 0
        self._gaps = GapDetector(self.nominal_fps, gap_factor)
        self.lost_frames = 0
        self._stalled = False

    def open(self) -> None:
        if self.serial is not None:  # identity from the serial, never the enumeration order
            self.device = device_for_serial(self.serial, self.by_id)
        if not os.path.exists(self.device):
            raise DeviceError(
                f"camera '{self.name}': {self.device} does not exist; check the camera is "
                "plugged in and the rig config names it (ls /dev/v4l/by-id/ for stable names)"
            )
        if not os.access(self.device, os.R_OK | os.W_OK):
            raise DeviceError(
                f"camera '{self.name}': no permission to open {self.device}; add the user to "
                "the 'video' group"
            )
        cap = cv2.VideoCapture(self.device, cv2.CAP_V4L2)
        if not cap.isOpened():
            raise DeviceError(
                f"camera '{self.name}': OpenCV's V4L2 backend could not open {self.device}"
            )
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self.fourcc))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        cap.set(cv2.CAP_PROP_FPS, self.nominal_fps)
        if not cap.set(cv2.CAP_PROP_BUFFERSIZE, self.buffers):
            cap.release()
            raise DeviceError(
                f"camera '{self.name}' ({self.device}): the driver did not take "
                f"{self.buffers} buffers; try fewer (buffers= in the camera's URI)"
            )
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)  # mono formats: keep the sensor's bytes
        cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, 1000)
        self._timeout_s = 1.0
        if self.exposure is not None:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2: 1 = manual
            cap.set(cv2.CAP_PROP_EXPOSURE, self.exposure)
        if self.gain is not None:
            cap.set(cv2.CAP_PROP_GAIN, self.gain)
        got = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        if got != (self.width, self.height):
            cap.release()
            raise DeviceError(
                f"camera '{self.name}' ({self.device}) gives {got[0]}x{got[1]}, the config asks "
                f"{self.width}x{self.height}; set width/height to a size the camera supports "
                "(v4l2-ctl --list-formats-ext)"
            )
        self._cap = cap

    def read(self, timeout_s: float = 1.0) -> FrameRecord | None:
        if self._cap is None:
            raise DeviceError(f"camera '{self.name}': read() before open()")
        if timeout_s != self._timeout_s:
            self._cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(timeout_s * 1000))
            self._timeout_s = timeout_s
        # a False grab is a stall or an unplug, told apart by the device node
        ok = self._cap.grab()
        now = time.monotonic_ns()
        if not ok:
            if not os.path.exists(self.device):
                raise DeviceError(f"camera '{self.name}': {self.device} disappeared (unplugged?)")
            self._stalled = True
            return None
        ok, img = self._cap.retrieve()
        if not ok or img is None:
            return None
        flags = FrameFlags.STALL_BEFORE if self._stalled else FrameFlags.NONE
        self._stalled = False
        img = _to_mono(img, self.width, self.height)
        if img is None:
            flags |= FrameFlags.CORRUPT
            img = np.zeros((self.height, self.width), np.uint8)
        stamp_ns = int(round(self._cap.get(cv2.CAP_PROP_POS_MSEC) * 1e6))
        if stamp_ns <= 0 or abs(stamp_ns - now) > _CLOCK_MISMATCH_NS:
            stamp_ns = now
            flags |= FrameFlags.TIMESTAMP_ESTIMATED
        lost = self._gaps.step(stamp_ns)
        if lost:
            flags |= FrameFlags.GAP_BEFORE
            self.lost_frames += lost
            self._count += lost
        rec = FrameRecord(self.name, self._count, stamp_ns, None, int(flags), img)
        self._count += 1
        return rec

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def _to_mono(img: np.ndarray, width: int, height: int) -> np.ndarray | None:
    """The luma plane of what OpenCV returned with CONVERT_RGB off; None if it is short."""
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.size == width * height:
        return img.reshape(height, width)
    if img.size == 2 * width * height:  # packed YUYV: luma is every other byte
        return img.reshape(height, 2 * width)[:, ::2]
    return None


def from_uri(uri: SourceURI, name: str, **options) -> V4L2Source:
    serial = uri.params.get("serial")
    if not uri.target and serial is None:
        raise InputError(
            f"camera '{name}': v4l2: URI needs a device, e.g. v4l2:/dev/video0 "
            "or v4l2:?serial=ABC123"
        )
    kw = dict(
        width=uri.get_int("width", 512),
        height=uri.get_int("height", 384),
        fps=uri.get_float("fps", NOMINAL_FPS),
        fourcc=uri.params.get("fourcc", "GREY"),
        exposure=uri.get_float("exposure"),
        gain=uri.get_float("gain"),
        buffers=uri.get_int("buffers", DEFAULT_BUFFERS),
        gap_factor=uri.get_float("gap_factor", 1.5),
    )
    unknown = set(uri.params) - set(kw) - {"serial"}
    if unknown:
        raise InputError(
            f"camera '{name}': unknown v4l2: parameter(s) {sorted(unknown)}; known: {sorted(kw)}"
        )
    if len(kw["fourcc"]) != 4:
        raise InputError(
            f"camera '{name}': fourcc must be 4 characters (e.g. GREY, Y800, MJPG), "
            f"got {kw['fourcc']!r}"
        )
    kw["serial"] = serial
    kw.update(options)
    return V4L2Source(name, uri.target, **kw)

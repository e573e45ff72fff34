"""The frame record every camera source gives, and opening a source by URI.

Sources are named by URI:

- ``v4l2:/dev/video0?width=512&height=384&fps=300&fourcc=GREY&exposure=...&gain=...``
- ``file:path/to/video.mkv?pace=realtime|fast&fps=300``
- ``sim:<scene>?seed=0&...`` (a virtual camera from ``simulators``)

Every source yields :class:`FrameRecord`; a source that is disconnected or missing raises
:class:`visemecap.errors.DeviceError`, and ``read`` returning ``None`` means a timeout (a stall).
"""

from __future__ import annotations

import enum
import importlib
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable
from urllib.parse import parse_qsl, urlsplit

import numpy as np

from visemecap.errors import InputError


class FrameFlags(enum.IntFlag):
    """Bitmask stored with every frame (``FrameRecord.flags``, ``uint32`` in the session file)."""

    NONE = 0
    GAP_BEFORE = 1  # frames were lost just before this one (timestamp or sequence gap)
    SYNTHETIC = 2  # rendered by a simulator, not seen by a sensor
    CORRUPT = 4  # the source delivered a damaged or short buffer
    STALL_BEFORE = 8  # the source timed out at least once before delivering this frame
    TIMESTAMP_ESTIMATED = 16  # host_ns is not the driver's buffer timestamp (e.g. from fps)
    TRIGGERED = 32  # host_ns is the frame trigger pulse's time on the beat clock (genlock)


@dataclass
class FrameRecord:
    """One frame from one camera.

    Attributes
    ----------
    camera : str
        Camera name from the rig config.
    index : int
        The source's own frame number (``file:``: the frame's index in the video).
    host_ns : int
        Host ``CLOCK_MONOTONIC`` time of the exposure in ns (the ``time.monotonic_ns`` base).
    sequence : int or None
        Driver sequence number, ``None`` when the source has none.
    flags : int
        :class:`FrameFlags` bitmask.
    image : numpy.ndarray
        ``(height, width)`` ``uint8``.
    """

    camera: str
    index: int
    host_ns: int
    sequence: int | None
    flags: int
    image: np.ndarray


@runtime_checkable
class CameraSource(Protocol):
    """What the capture worker drives. ``read`` returns ``None`` on timeout (a stall) and
    raises :class:`~visemecap.errors.DeviceError` on disconnect or a missing device."""

    name: str
    width: int
    height: int
    nominal_fps: float

    def open(self) -> None: ...

    def read(self, timeout_s: float = 1.0) -> FrameRecord | None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class SourceURI:
    """A parsed source URI: ``scheme:target?key=value&...``."""

    scheme: str
    target: str
    params: dict[str, str]

    def get_int(self, key: str, default: int | None = None) -> int | None:
        return _convert(self, key, default, int, "an integer")

    def get_float(self, key: str, default: float | None = None) -> float | None:
        return _convert(self, key, default, float, "a number")


#: Numeric URI parameters that every source reads the same way: (type, lowest, highest,
#: meaning). Checked when a rig config is read and again when a source is made from a URI.
URI_RANGES = {
    "fps": (float, 1, 2000, "frame rate, frames per second"),
    "width": (int, 1, 16384, "image width, px"),
    "height": (int, 1, 16384, "image height, px"),
}


def _convert(uri: SourceURI, key, default, kind, what):
    if key not in uri.params:
        return default
    where = f"camera URI '{uri.scheme}:{uri.target}': parameter {key}={uri.params[key]!r}"
    try:
        value = kind(uri.params[key])
    except ValueError:
        raise InputError(f"{where} is not {what}") from None
    if not math.isfinite(value):
        raise InputError(f"{where} is not a finite number")
    if key in URI_RANGES:
        _, low, high, meaning = URI_RANGES[key]
        if not low <= value <= high:
            raise InputError(f"{where} is out of range: {key} ({meaning}) is {low} to {high}")
    return value


def check_uri(uri: str) -> SourceURI:
    """Parse a URI and check its shared numeric parameters (:data:`URI_RANGES`); InputError
    naming the parameter and its range if one is malformed or out of range."""
    parsed = parse_uri(uri)
    for key in URI_RANGES.keys() & parsed.params.keys():
        kind = URI_RANGES[key][0]
        _convert(parsed, key, None, kind, "an integer" if kind is int else "a number")
    return parsed


SCHEMES = {
    "v4l2": "visemecap.rig.cameras.v4l2",
    "file": "visemecap.rig.cameras.file",
    "sim": "visemecap.rig.cameras.sim",
}


def parse_uri(uri: str) -> SourceURI:
    """Split ``scheme:target?k=v&...`` into a :class:`SourceURI`; InputError if malformed."""
    scheme, sep, _ = uri.partition(":")
    if not sep or scheme not in SCHEMES:
        raise InputError(
            f"camera URI {uri!r}: unknown or missing scheme; use one of "
            + ", ".join(f"'{s}:'" for s in SCHEMES)
            + " (e.g. v4l2:/dev/video0?fps=300, file:take.mkv, sim:speaker)"
        )
    parts = urlsplit(uri)
    # urlsplit keeps "//host/path" apart; we only use the path-like target
    target = (parts.netloc + parts.path) if parts.netloc else parts.path
    try:
        params = dict(
            parse_qsl(parts.query, keep_blank_values=True, strict_parsing=bool(parts.query))
        )
    except ValueError:
        raise InputError(
            f"camera URI {uri!r}: malformed query '{parts.query}' (use k=v&k=v)"
        ) from None
    return SourceURI(scheme, target, params)


def open_source(uri: str, name: str, **options) -> CameraSource:
    """Create (but do not open) the camera source a URI names.

    Parameters
    ----------
    uri : str
        ``v4l2:...``, ``file:...`` or ``sim:...`` (see the module docstring).
    name : str
        The camera's name from the rig config (becomes ``FrameRecord.camera``).
    **options
        Source-specific settings; they override the URI's query parameters
        (e.g. ``pace="fast"`` for ``file:``, ``speaker=...``/``camera_model=...`` for ``sim:``).

    Raises
    ------
    InputError
        Unknown scheme or malformed parameters.
    DeviceError
        Raised by ``open()`` when the device is missing or cannot be configured.
    """
    parsed = check_uri(uri)
    module = importlib.import_module(SCHEMES[parsed.scheme])
    return module.from_uri(parsed, name, **options)


class EndOfStream(Exception):
    """Raised by ``read`` of a finite source (``file:``) when it has no more frames."""

"""Hand-over from the rig's threads to the console: the latest preview per camera, the cue,
the beat.

Capture threads call :meth:`ConsoleFeed.offer_frame` for every frame. It returns at once
unless the camera's preview is due (``rate_hz``), and then only copies a strided, downscaled
view of the frame: no lock, no queue, no waiting. The console's server thread reads whatever
preview is latest; older ones are simply replaced (dropped). Assigning one attribute is atomic
under the GIL, so a reader sees either the old or the new preview, never half of one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from visemecap.rig.takes import Cue


@dataclass(frozen=True)
class FramePreview:
    """One downscaled frame as the console shows it.

    ``image`` is ``(h, w)`` uint8, ``markers`` ``(n_markers, 2)`` float32 in the preview's
    pixels (NaN = not found), ``led`` the LED brightness of this frame and ``led_peak`` the
    brightest LED since the previous preview (grey levels; NaN when not tracked), ``step``
    the downscale factor, ``host_ns`` the frame's host time (monotonic ns).
    """

    camera: str
    index: int
    host_ns: int
    image: np.ndarray
    markers: np.ndarray
    led: float
    led_peak: float
    step: int


@dataclass
class CameraFeed:
    """What the console knows of one camera: its layout and its latest preview."""

    name: str
    width: int
    height: int
    marker_names: list[str]
    step: int
    latest: FramePreview | None = None
    led_low: float = math.inf  # LED brightness range seen so far, for the on/off decision
    led_high: float = -math.inf
    _due_ns: int = 0
    _peak: float = -math.inf


@dataclass
class ConsoleFeed:
    """Everything the console shows that the rig's threads hand over (see the module
    docstring). ``board`` is the daemon's :class:`~visemecap.rig.status.StatusBoard` (read,
    never written), ``on_control`` gives an operator command (``next``, ``redo``, ...)."""

    rate_hz: float = 12.0  # previews per camera and second: each one costs a browser's paint
    max_width: int = 320
    board: object | None = None
    tempo_spm: float = 0.0  # beats per minute, for the time left in a take
    on_control: Callable[[str], None] | None = None
    cameras: dict[str, CameraFeed] = field(default_factory=dict)
    cue: Cue | None = None
    beats: int = 0
    last_beat_ns: int = 0
    outcome: str = ""  # how the session ended ('' while it runs)
    # rig layout's step, when it serves the console: {"phase": grabbing|labelled|failed|
    # written, "message": what the operator is to do} (None while recording)
    layout: dict | None = None
    started_ns: int = field(default_factory=time.monotonic_ns)

    def add_camera(self, name: str, width: int, height: int, marker_names) -> None:
        step = max(1, math.ceil(width / self.max_width))
        self.cameras[name] = CameraFeed(name, int(width), int(height), list(marker_names), step)

    # --- from the capture path: never waits ---------------------------------------------------
    def offer_frame(
        self, camera: str, index: int, host_ns: int, image, markers, led: float
    ) -> None:
        """A frame arrived (called for every frame; the copy is made only when due).

        ``image`` is the full ``(height, width)`` frame (may be a view into a ring slot: it is
        copied here, before the caller releases the slot), ``markers`` ``(n, 2)`` in full-frame
        pixels, ``led`` the frame's LED brightness.
        """
        cam = self.cameras.get(camera)
        if cam is None:
            return
        if led > cam._peak:
            cam._peak = led
        now = time.monotonic_ns()
        if now < cam._due_ns:
            return
        # due on one grid of instants for every camera (a period apart from the feed's start):
        # the rate stays rate_hz whatever the camera's frame interval, and the cameras'
        # previews of one instant reach a page together, drawn in one paint instead of one each
        period = int(1e9 / self.rate_hz)
        cam._due_ns = now + period - (now - self.started_ns) % period
        s = cam.step
        small = np.array(image[::s, ::s])  # a copy: the ring slot is reused after release
        n = len(cam.marker_names)
        mk = np.asarray(markers, np.float32)[:n].reshape(-1, 2) / s
        peak, cam._peak = cam._peak, -math.inf
        if math.isfinite(peak):
            cam.led_low, cam.led_high = min(cam.led_low, peak, led), max(cam.led_high, peak)
        cam.latest = FramePreview(camera, int(index), int(host_ns), small, mk, float(led), peak, s)

    def show_still(self, camera: str, index: int, image, markers) -> None:
        """Show one frame as it is (``rig layout``'s labelled reference frame), not paced:
        ``image`` ``(height, width)``, ``markers`` ``(n, 2)`` full-frame pixels named by the
        camera's ``marker_names``. ``index`` must grow from one shown frame to the next."""
        cam = self.cameras[camera]
        s = cam.step
        small = np.array(image[::s, ::s])
        mk = np.asarray(markers, np.float32).reshape(-1, 2) / s
        nan = math.nan
        cam.latest = FramePreview(camera, int(index), time.monotonic_ns(), small, mk, nan, nan, s)

    def show_layout(self, phase: str, message: str) -> None:
        self.layout = {"phase": phase, "message": message}

    def beat(self, host_ns: int) -> None:
        self.beats += 1
        self.last_beat_ns = int(host_ns)

    def show(self, cue: Cue) -> None:
        self.cue = cue

    def end(self, outcome: str) -> None:
        self.outcome = outcome

"""Per-camera marker tracking of a frame stream: detect, label once, track, LED.

:class:`MarkerPipeline` is what a capture worker runs on every frame. Until the layout has
been labelled from a reference frame, every marker is NaN; after that the tracker keeps the
identities. The detection threshold is re-estimated every ``threshold_every`` frames (the
background changes slowly, and the estimate costs a fifth of a detection).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import cv2
import numpy as np

from visemecap.errors import InputError
from visemecap.rig.tracking.detect import DetectParams, auto_threshold, detect_markers
from visemecap.rig.tracking.layout import label_reference
from visemecap.rig.tracking.led import led_brightness
from visemecap.rig.tracking.track import MarkerTracker, TrackParams


@dataclass
class TrackingConfig:
    """How one camera's frames are tracked (picklable: it is sent to the capture worker).

    Attributes
    ----------
    template_xy : (n_markers, 2)
        The face model's marker layout as this camera should see it (px).
    marker_names : list of str
    led_roi : (x, y, w, h) or None
        Rectangle of the metronome LED (excluded from marker detection); None = no LED.
    detect, track : detection and tracking settings
    threshold_every : int
        Frames between threshold estimates.
    relabel_gap_s, relabel_fraction : float
        Label afresh from the layout after a gap in the stream longer than this, or when
        fewer than this fraction of the markers are tracked.
    max_label_rms_px : float
        A labelling whose layout fit is worse than this is refused (markers stay NaN until a
        frame with the face near neutral): a mouth wide open does not fit the layout, and a
        forced fit would swap lip and chin markers.
    label_retry_frames : int
        Frames skipped between labelling attempts while unlabelled.
    roi_margin_px : float or None
        Once labelled, detection searches the markers' bounding box grown by this margin
        (None: the whole frame). Labelling always searches the whole frame.
    polarity : str
        ``"bright"`` markers on a dark background, or ``"dark"`` ones on a bright background
        (detected on the inverted frame; the LED is measured on the frame as it is).
    anchored : bool
        ``template_xy`` is where the markers were in this camera's reference frame (a
        layout from ``rig layout``): labelling starts from it as it is (see
        :func:`rig.tracking.layout.label_reference`).
    """

    template_xy: np.ndarray
    marker_names: list[str]
    led_roi: tuple[int, int, int, int] | None = None
    detect: DetectParams = field(default_factory=DetectParams)
    track: TrackParams = field(default_factory=TrackParams)
    threshold_every: int = 30
    relabel_gap_s: float = 0.05
    relabel_fraction: float = 0.5
    max_label_rms_px: float = 2.5
    label_retry_frames: int = 5
    roi_margin_px: float | None = 40.0
    polarity: str = "bright"
    anchored: bool = False


@dataclass
class FrameResult:
    """Tracking output of one frame.

    Attributes
    ----------
    markers2d : (n_markers, 2) float32
        px, NaN where not seen (all NaN before labelling).
    led : float
        LED brightness (grey level), NaN without an LED rectangle.
    n_detections : int
    labelled : bool
        Whether the layout has been labelled yet.
    """

    markers2d: np.ndarray
    led: float
    n_detections: int
    labelled: bool


_COMPILED = False
_COMPILING = threading.Lock()  # the daemon's camera threads start their workers at once


def compile_tracking() -> None:
    """Compile the detector's and tracker's inner loops (or load them from numba's cache in
    ``__pycache__``) for the argument types frames give them; once per process.

    A fresh checkout compiles for seconds (about 10 s on a loaded 2-core machine), a later
    start loads the cache in about one: :class:`MarkerPipeline` calls this when it is made,
    which a capture worker does before it opens its camera, and
    :meth:`rig.ring.CaptureWorker.start` before it starts the worker, so no frame waits for a
    compilation. Threads starting cameras at once share one compilation.
    """
    if _COMPILED:  # (checked first: a forked child must not touch a lock copied held)
        return
    with _COMPILING:
        _compile_tracking()


def _compile_tracking() -> None:
    global _COMPILED
    if _COMPILED:
        return
    # two dots whose rectangles overlap (the drawn-pixels path), a third searched in a
    # region, then a marker lost, found again far away (the rescue pass) and a frame with
    # no detection
    frame = np.zeros((40, 60), np.uint8)
    frame[10:14, 10:14] = frame[14:18, 14:18] = frame[25:29, 40:44] = 200
    # OpenCV without its thread pool here: a process that forks capture workers after this
    # must not hold pool threads (their locks would be copied held)
    n_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        detect_markers(frame, DetectParams(threshold=100))
        det = detect_markers(
            frame, DetectParams(threshold=100, exclude=[(0, 0, 2, 2)]), (30, 15, 25, 20)
        )
    finally:
        cv2.setNumThreads(n_threads)
    start = np.array([[41.5, 26.5], [5.0, 5.0], [20.0, 30.0]])
    tracker = MarkerTracker(start, 0)
    tracker.update(np.r_[det.xy, [[5.0, 5.0]]], 3_000_000)
    tracker.update(np.r_[det.xy, [[5.0, 25.0]]], 6_000_000)
    tracker.update(np.zeros((0, 2)), 9_000_000)
    tracker.bounds()
    _COMPILED = True


class MarkerPipeline:
    """Stateful per-camera tracker (see the module docstring)."""

    def __init__(self, config: TrackingConfig):
        compile_tracking()
        self.config = config
        self.n_markers = len(config.template_xy)
        if len(config.marker_names) != self.n_markers:
            raise InputError(
                f"tracking config: {len(config.marker_names)} marker names for a layout of "
                f"{self.n_markers} points"
            )
        self.detect_params = DetectParams(**{**config.detect.__dict__})
        if config.led_roi is not None:
            self.detect_params.exclude = list(self.detect_params.exclude) + [tuple(config.led_roi)]
        self._fixed_threshold = config.detect.threshold
        self._frames = 0
        self.tracker: MarkerTracker | None = None
        self.label_error: str | None = None
        self.relabelled = 0
        self._label_wait = 0

    def process(self, image: np.ndarray, host_ns: int) -> FrameResult:
        """Track one ``(height, width)`` ``uint8`` frame taken at ``host_ns``."""
        raw = image
        if self.config.polarity == "dark":
            image = cv2.bitwise_not(image)
        if self._fixed_threshold is None and self._frames % self.config.threshold_every == 0:
            self.detect_params.threshold = None
            self.detect_params.threshold = auto_threshold(image, self.detect_params)
        self._frames += 1
        roi = None
        if self.tracker is not None and self.config.roi_margin_px is not None:
            # search only around the face: a quarter of the frame, a third of the cost
            x_lo, y_lo, x_hi, y_hi = self.tracker.bounds()
            margin = self.config.roi_margin_px
            x0, y0 = math.floor(x_lo - margin), math.floor(y_lo - margin)
            roi = (x0, y0, math.ceil(x_hi + margin) - x0, math.ceil(y_hi + margin) - y0)
        det = detect_markers(image, self.detect_params, roi)
        led = (
            led_brightness(raw, self.config.led_roi)
            if self.config.led_roi is not None
            else float("nan")
        )
        if self.tracker is not None and (
            host_ns - self.tracker.last_ns > self.config.relabel_gap_s * 1e9
            or self.tracker.n_seen < self.config.relabel_fraction * self.n_markers
        ):
            # after a gap in the stream (or most markers lost at once) predictions mean
            # little: label the frame afresh from the layout rather than risk swaps
            self.tracker = None
            self.relabelled += 1
        if self.tracker is None:
            if self._label_wait > 0:  # a failed labelling costs ~10 ms: not every frame
                self._label_wait -= 1
                return FrameResult(
                    np.full((self.n_markers, 2), np.nan, np.float32), led, len(det.xy), False
                )
            try:
                match = label_reference(
                    det.xy, self.config.template_xy, anchored=self.config.anchored
                )
                if match.rms_px > self.config.max_label_rms_px:
                    raise InputError(
                        f"layout fits the frame with {match.rms_px:.1f} px RMS (limit "
                        f"{self.config.max_label_rms_px} px): the face is not near its neutral pose"
                    )
            except InputError as exc:
                # wait for a frame that labels cleanly rather than guess identities
                self.label_error = str(exc)
                self._label_wait = self.config.label_retry_frames
                xy = np.full((self.n_markers, 2), np.nan, np.float32)
                return FrameResult(xy, led, len(det.xy), False)
            layout = np.where(
                np.isnan(match.xy),
                (self.config.template_xy @ match.transform[:, :2].T + match.transform[:, 2]),
                match.xy,
            )
            self.tracker = MarkerTracker(match.xy, host_ns, self.config.track, layout_xy=layout)
            self.label_error = None
            return FrameResult(match.xy.astype(np.float32), led, len(det.xy), True)
        upd = self.tracker.update(det.xy, host_ns)
        return FrameResult(upd.xy, led, len(det.xy), True)


def layout_tracking_config(
    camera, layout_points, marker_names, led_roi=None, **kw
) -> TrackingConfig:
    """Tracking config for a calibrated camera looking at a marker layout at rest.

    Parameters
    ----------
    camera : calibration.model.PinholeCamera
        The camera's model (world = the speaker's head frame at rest, mm).
    layout_points : (n_markers, 3)
        The layout in that frame, mm, e.g. the face model's neutral markers
        (``model.markers_from_vertices(model.neutral)``; rig does not import the toolkit).
    marker_names : list of str
    led_roi : (x, y, w, h), optional
        The metronome LED's rectangle in this camera's image.
    **kw
        Other :class:`TrackingConfig` fields.
    """
    from visemecap.rig.tracking.layout import template_from_points

    return TrackingConfig(
        template_from_points(layout_points, camera), list(marker_names), led_roi=led_roi, **kw
    )


def tracking_config_to_json(config: TrackingConfig) -> str:
    """A tracking config as JSON text (stored in the session beside the 2D rows it made).
    Floats are written with ``repr``, so :func:`tracking_config_from_json` gives back the
    same values bit for bit."""
    import dataclasses
    import json

    d = dataclasses.asdict(config)
    d["template_xy"] = np.asarray(config.template_xy, dtype=np.float64).tolist()
    return json.dumps(d)


def tracking_config_from_json(text: str) -> TrackingConfig:
    """The :class:`TrackingConfig` that :func:`tracking_config_to_json` wrote.

    Raises
    ------
    InputError
        The text is not such a config.
    """
    import json

    try:
        d = json.loads(text)
        detect = DetectParams(**{**d.pop("detect")})
        detect.exclude = [tuple(r) for r in detect.exclude]
        return TrackingConfig(
            template_xy=np.array(d.pop("template_xy"), dtype=np.float64),
            marker_names=list(d.pop("marker_names")),
            led_roi=None if d.get("led_roi") is None else tuple(d.pop("led_roi")),
            detect=detect,
            track=TrackParams(**d.pop("track")),
            **{k: v for k, v in d.items() if k != "led_roi"},
        )
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        raise InputError(f"not a stored tracking config: {exc}") from None

"""Virtual high-speed camera: the synthetic speaker's markers as bright dots on a dark face.

A :class:`Scene` says where the markers are (world mm) at any time and when the metronome
beats. :class:`VirtualCamera` renders frame ``k`` of one camera of a rig: it exposes from
``phase + k * period_real`` for ``exposure_s`` (the real period differs from the nominal by
``rate_ppm``), moves each marker along its path during the exposure (motion blur), projects
it through the camera model (:class:`calibration.model.PinholeCamera`, lens distortion
included), draws it as a pixel-integrated Gaussian spot with shot noise, adds the metronome
LED (brightness proportional to the part of the exposure it was lit), a dim face, read noise,
and quantises to 8 bits. It records its own truth: the true 2D position of every marker at
mid-exposure, its visibility, and the true exposure times.

Timestamps: ``host_ns = t0_ns + (mid-exposure + latency_s) * 1e9 + jitter``, i.e. the camera's
timestamps run ``latency_s`` late, as a USB camera's do; the LED sync check is there to find
that latency.

Faults are injected by :class:`Faults` (dropped frames, a stall, a disconnect, occlusions).
"""

from __future__ import annotations

import threading
import zlib
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.special import erf

from visemecap.calibration.model import PinholeCamera, StereoRig
from visemecap.frame_rate import NOMINAL_FPS

# --- scenes -------------------------------------------------------------------------------


class Scene:
    """Where the markers are. Subclasses implement :meth:`markers_world` and set
    ``marker_names``, ``beat_times_s`` (seconds from the scene's start) and ``layout_world``
    (the face model's neutral layout, for labelling)."""

    marker_names: list[str]
    layout_world: np.ndarray  # (n_markers, 3) mm
    face_world: tuple[np.ndarray, np.ndarray] | None = None  # (vertices, triangles) for the face

    def markers_world(self, times_s: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        """(n, n_markers, 3) mm at ``times_s`` (n,)."""
        raise NotImplementedError

    def beats_between(self, t0_s: float, t1_s: float) -> np.ndarray:
        b = self.beat_times_s
        return b[(b >= t0_s) & (b <= t1_s)]


class SpeakerScene(Scene):
    """The synthetic speaker reading VCV items back to back on the metronome's beats.

    The items follow a seeded shuffle of the corpus; the head moves by one continuous slow
    rigid motion over the whole scene (the speaker's own per-utterance head motion would jump
    between utterances). Utterances are simulated lazily as time advances.

    Parameters
    ----------
    seed : int
    preset : ``"female"`` or ``"male"``
    speed_spm : int
        Metronome tempo (syllables per minute).
    """

    def __init__(self, seed: int = 0, preset: str = "female", speed_spm: int = 100):
        from visemecap.simulators.speaker import SyntheticSpeaker

        self.speaker = SyntheticSpeaker(preset, seed=seed)
        self.speed_spm = speed_spm
        model = self.speaker.model
        self.marker_names = list(model.marker_names)
        self.layout_world = model.markers_from_vertices(model.neutral)
        self.face_world = (model.neutral, model.triangles)
        rng = np.random.default_rng([seed, 7])
        items = list(self.speaker.corpus.vcv_items)
        self._order = [items[i] for i in rng.permutation(len(items))]
        self._starts = [0.0]
        self._utts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._period = 60.0 / speed_spm
        self._beats: list[float] = []
        self._plans = []
        self._extend_until(10.0)

    def _extend_until(self, t_s: float) -> None:
        while self._starts[-1] <= t_s:
            k = len(self._plans)
            item = self._order[k % len(self._order)]
            plan = self.speaker.vcv_plan(item, self.speed_spm, k // len(self._order))
            start = self._starts[-1]
            beats = [start + b for b in plan.beats_s]
            if self._beats and abs(beats[0] - self._beats[-1]) < 1e-9:
                beats = beats[1:]  # a window's last beat is the next one's first
            self._beats.extend(beats)
            self._plans.append(plan)
            self._starts.append(start + plan.duration_s)

    @property
    def beat_times_s(self) -> np.ndarray:
        return np.asarray(self._beats)

    def beats_between(self, t0_s, t1_s):
        self._extend_until(t1_s + 1.0)
        return super().beats_between(t0_s, t1_s)

    _BATCH = 8  # utterances simulated together (the speaker vectorises them)
    _AHEAD = 2  # when time reaches this many utterances before the simulated end, the next
    # batch is simulated in a background thread, so a real-time stream does not pause

    def warm(self, until_s: float = 10.0) -> None:
        """Simulate the utterances up to ``until_s`` now (one vectorised batch)."""
        self._extend_until(until_s)
        todo = [
            j for j in range(len(self._plans)) if j not in self._utts and self._starts[j] <= until_s
        ]
        self._simulate(todo)

    def _simulate(self, ks: list[int]) -> None:
        if not ks:
            return
        for j, utt in zip(ks, self.speaker.speak_many([self._plans[j] for j in ks])):
            ts = utt.times_s + self._starts[j]
            pose = self.speaker.head_pose(ts, "scene")  # one continuous head motion
            world = (
                np.einsum("nij,nmj->nmi", pose[:, :3, :3], utt.markers_head) + pose[:, None, :3, 3]
            )
            self._utts[j] = (ts, world)

    def _utterance(self, k: int):
        worker = getattr(self, "_worker", None)
        if k not in self._utts and worker is not None:
            worker.join()  # it is simulating this one already
        if k not in self._utts:
            batch = self._BATCH if self._utts else 2  # short runs need little speech
            self._extend_until(self._starts[min(k + batch, len(self._starts) - 1)] + 1.0)
            self._simulate([j for j in range(k, k + batch) if j < len(self._plans)])
        ahead = k + self._AHEAD
        if ahead not in self._utts and (worker is None or not worker.is_alive()):
            self._extend_until(self._starts[min(ahead + self._BATCH, len(self._starts) - 1)] + 1.0)
            todo = [
                j
                for j in range(ahead, ahead + self._BATCH)
                if j < len(self._plans) and j not in self._utts
            ]
            self._worker = threading.Thread(target=self._simulate, args=(todo,), daemon=True)
            self._worker.start()
        for old in [j for j in self._utts if j < k - 2]:  # keep memory flat in long runs
            self._utts.pop(old, None)
        return self._utts[k]

    def markers_world(self, times_s):
        t = np.atleast_1d(np.asarray(times_s, dtype=np.float64))
        self._extend_until(float(t.max()) + 1.0)
        starts = np.asarray(self._starts)
        which = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self._plans) - 1)
        out = np.empty((len(t), len(self.marker_names), 3))
        for k in np.unique(which):
            sel = which == k
            ts, mw = self._utterance(int(k))
            # linear interpolation between the speaker's frames
            pos = np.interp(t[sel], ts, np.arange(len(ts)))
            i0 = np.clip(np.floor(pos).astype(int), 0, len(ts) - 2)
            f = (pos - i0)[:, None, None]
            out[sel] = (1 - f) * mw[i0] + f * mw[i0 + 1]
        return out


# --- the camera ---------------------------------------------------------------------------


def default_sim_rig(
    width: int = 512,
    height: int = 384,
    distance_mm: float = 600.0,
    yaw_deg: float = 12.0,
    focal_px: float = 1000.0,
) -> StereoRig:
    """Two cameras ``distance_mm`` in front of the face, yawed +-``yaw_deg`` towards it.

    World frame (the speaker's head frame at rest): x to the speaker's left, y up, z forward
    out of the face. The cameras look back along -z at the middle of the face.
    """
    target = np.array([0.0, -6.0, 0.0])
    cams = []
    for name, sign in (("left", -1.0), ("right", 1.0)):
        a = np.deg2rad(sign * yaw_deg)
        centre = target + distance_mm * np.array([np.sin(a), 0.0, np.cos(a)])
        z = target - centre
        z /= np.linalg.norm(z)
        x = np.cross(np.array([0.0, -1.0, 0.0]), z)  # image x right, y down
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        r = np.stack([x, y, z])
        rvec = cv2.Rodrigues(r)[0].ravel()
        k = np.array([[focal_px, 0, (width - 1) / 2], [0, focal_px, (height - 1) / 2], [0, 0, 1]])
        cams.append(
            PinholeCamera(
                name, (width, height), k, np.array([-0.05, 0.02, 0, 0, 0]), rvec, -r @ centre
            )
        )
    return StereoRig(cams, {"simulated": True})


@dataclass
class SensorModel:
    """Image formation (grey levels, DN; pixels).

    Attributes
    ----------
    noise_sigma : read noise, DN.
    shot_gain : photon (shot) noise variance per DN of signal.
    dot_sigma_px : spot size of a marker (Gaussian sigma), px.
    dot_peak : peak brightness of a still marker above the face, DN.
    face_level, room_level : brightness of the (matt, dark) face and the room, DN.
    led_on, led_off : LED brightness lit and dark, DN.
    exposure_s : exposure time (at most the frame period).
    blur_samples : positions along the motion during the exposure.
    """

    noise_sigma: float = 2.0
    shot_gain: float = 0.05
    dot_sigma_px: float = 1.3
    dot_peak: float = 170.0
    face_level: float = 22.0
    room_level: float = 8.0
    led_on: float = 230.0
    led_off: float = 12.0
    exposure_s: float = 0.003
    blur_samples: int = 3


@dataclass
class TimingModel:
    """Frame times.

    Attributes
    ----------
    fps : nominal frame rate.
    rate_ppm : the camera's real rate error (its frames come this much slower, ppm).
    latency_s : timestamps lag mid-exposure by this much.
    jitter_s : standard deviation of timestamp jitter.
    phase_s : first exposure's start after the scene's start (the camera is free-running, not
        in step with the metronome); None = drawn from the camera's seed in [0, period).
    """

    fps: float = NOMINAL_FPS
    rate_ppm: float = 0.0
    latency_s: float = 0.0015
    jitter_s: float = 50e-6
    phase_s: float | None = None


@dataclass
class Occlusion:
    """Markers (by index) hidden from ``start_s`` for ``duration_s`` (a hand, a hair strand)."""

    markers: tuple[int, ...]
    start_s: float
    duration_s: float


@dataclass
class Faults:
    """Injected failures (times in seconds from the start of streaming).

    Attributes
    ----------
    drop_frames : frame indices never delivered.
    drop_rate : probability of losing any other frame.
    stall_at_s, stall_s : the camera stops delivering for ``stall_s`` (frames lost).
    disconnect_at_s : the camera disappears (reads raise DeviceError from then on).
    occlusions : markers hidden over intervals.
    """

    drop_frames: tuple[int, ...] = ()
    drop_rate: float = 0.0
    stall_at_s: float | None = None
    stall_s: float = 0.0
    disconnect_at_s: float | None = None
    occlusions: list[Occlusion] = field(default_factory=list)


@dataclass
class FrameTruth:
    """What really happened in frame ``index``.

    Attributes
    ----------
    index : int
    exposure_start_s, exposure_end_s : float, seconds from the scene's start.
    timestamp_ns : int, the timestamp the camera reports (t0 not added: scene base).
    xy : (n_markers, 2) float64, true projected marker positions at mid-exposure, px.
    visible : (n_markers,) bool, drawn (in the image, not occluded, in front of the camera).
    led_fraction : float, fraction of the exposure the LED was lit.
    """

    index: int
    exposure_start_s: float
    exposure_end_s: float
    timestamp_ns: int
    xy: np.ndarray
    visible: np.ndarray
    led_fraction: float


class VirtualCamera:
    """Renders frames of one virtual camera (see the module docstring).

    Parameters
    ----------
    camera : PinholeCamera
    scene : Scene
    sensor, timing, faults : models (defaults: 300 fps, 2 DN read noise, 1.5 ms latency)
    led_roi : (x, y, w, h), where the metronome's LED appears; default bottom-left corner
    led_flash_s : how long the LED stays lit on each beat
    seed : noise seed (each camera should have its own)
    """

    def __init__(
        self,
        camera: PinholeCamera,
        scene: Scene,
        sensor: SensorModel | None = None,
        timing: TimingModel | None = None,
        faults: Faults | None = None,
        led_roi: tuple[int, int, int, int] | None = None,
        led_flash_s: float = 0.03,
        seed: int = 0,
    ):
        self.camera, self.scene = camera, scene
        self.sensor = sensor or SensorModel()
        self.timing = timing or TimingModel()
        self.faults = faults or Faults()
        self.width, self.height = camera.size
        self.led_roi = led_roi or (6, self.height - 22, 16, 16)
        self.led_flash_s = led_flash_s
        self.period_s = (1.0 / self.timing.fps) * (1 + self.timing.rate_ppm * 1e-6)
        if self.sensor.exposure_s > self.period_s:
            raise ValueError(f"exposure {self.sensor.exposure_s} s is longer than the frame period")
        self._seed = [seed, zlib.crc32(camera.name.encode())]
        self.rng = np.random.default_rng(self._seed)
        self.phase_s = (
            self.timing.phase_s
            if self.timing.phase_s is not None
            else float(self.rng.uniform(0, self.period_s))
        )
        self._background = self._render_background()
        # a bank of read noise; each frame takes a random window of it (cheap and unstructured)
        pad = 64
        self._pad = pad
        self._noise = [
            self.rng.normal(
                0, self.sensor.noise_sigma, (self.height + pad, self.width + pad)
            ).astype(np.float32)
            for _ in range(4)
        ]
        self._work = np.empty((self.height, self.width), np.float32)
        x, y, w, h = self.led_roi
        yy, xx = np.mgrid[0:h, 0:w]
        r = min(w, h) / 2 - 1
        self._led_mask = (((xx - (w - 1) / 2) ** 2 + (yy - (h - 1) / 2) ** 2) <= r * r).astype(
            np.float32
        )
        self._occ = [
            (np.asarray(o.markers, int), o.start_s, o.start_s + o.duration_s)
            for o in self.faults.occlusions
        ]

    # --- pieces -----------------------------------------------------------------------

    def _render_background(self) -> np.ndarray:
        s = self.sensor
        bg = np.full((self.height, self.width), s.room_level, np.float32)
        if self.scene.face_world is not None:
            verts, tris = self.scene.face_world
            px = self.camera.project(verts)
            poly = np.round(px[tris] * 16).astype(np.int32)  # 4 fractional bits
            ok = np.isfinite(px[tris]).all(axis=(1, 2))
            face = np.zeros_like(bg)
            cv2.fillPoly(face, list(poly[ok]), 1.0, lineType=cv2.LINE_AA, shift=4)
            face = cv2.GaussianBlur(face, (0, 0), 3.0)
            bg += (s.face_level - s.room_level) * face
        return bg

    #: External trigger: a function of frame indices ((n,) int) giving their exposure starts
    #: ((n,) float, s from the scene's start); None: free-running at ``phase_s + k * period_s``.
    trigger = None

    def frame_starts(self, index) -> np.ndarray:
        """Exposure start of frame(s) ``index``, s from the scene's start."""
        k = np.asarray(index)
        if self.trigger is not None:
            return np.asarray(self.trigger(k), dtype=np.float64)
        return self.phase_s + k * self.period_s

    def exposure(self, index: int) -> tuple[float, float]:
        """(start, end) of frame ``index``'s exposure, s from the scene's start."""
        start = float(self.frame_starts(index))
        return start, start + self.sensor.exposure_s

    def project_markers(self, times_s: np.ndarray) -> np.ndarray:
        """(n_times, n_markers, 2) px of the scene's markers."""
        pts = self.scene.markers_world(times_s)
        return self.camera.project(pts.reshape(-1, 3)).reshape(pts.shape[:-1] + (2,))

    def layout_template(self) -> np.ndarray:
        """The face model's neutral layout as this camera sees it, px (for labelling)."""
        return self.camera.project(self.scene.layout_world)

    def led_fraction(self, start_s: float, end_s: float) -> float:
        beats = self.scene.beats_between(start_s - self.led_flash_s, end_s)
        lit = np.clip(
            np.minimum(end_s, beats + self.led_flash_s) - np.maximum(start_s, beats), 0, None
        )
        return float(lit.sum() / (end_s - start_s))

    def _draw_dots(
        self, img: np.ndarray, paths: np.ndarray, visible: np.ndarray, rng: np.random.Generator
    ) -> None:
        """Add blurred spots: ``paths`` (n_markers, n_samples, 2) px along the exposure."""
        s = self.sensor
        r = int(np.ceil(3.5 * s.dot_sigma_px)) + 1
        centre = np.nanmean(paths, axis=1)
        span = (
            np.nanmax(np.abs(paths - centre[:, None]), axis=(0, 1)) if len(paths) else np.zeros(2)
        )
        r = r + int(np.ceil(np.nanmax(span))) if np.isfinite(span).all() else r
        base = np.round(centre).astype(int)
        off = np.arange(-r, r + 1)
        gx = base[:, 0, None] + off  # (n, k) pixel columns
        gy = base[:, 1, None] + off
        q = np.sqrt(2) * s.dot_sigma_px
        # pixel-integrated Gaussian per sample, separable in x and y
        fx = 0.5 * (
            erf((gx[:, None, :] + 0.5 - paths[..., 0, None]) / q)
            - erf((gx[:, None, :] - 0.5 - paths[..., 0, None]) / q)
        )
        fy = 0.5 * (
            erf((gy[:, None, :] + 0.5 - paths[..., 1, None]) / q)
            - erf((gy[:, None, :] - 0.5 - paths[..., 1, None]) / q)
        )
        amp = s.dot_peak * 2 * np.pi * s.dot_sigma_px**2
        spots = amp * np.einsum("nsi,nsj->nij", fy, fx) / paths.shape[1]
        if s.shot_gain > 0:
            spots += rng.normal(0, 1, spots.shape) * np.sqrt(s.shot_gain * spots)
        h, w = img.shape
        k = len(off)
        for m, y0, x0 in zip(np.nonzero(visible)[0], gy[visible, 0], gx[visible, 0]):
            if 0 <= y0 and y0 + k <= h and 0 <= x0 and x0 + k <= w:
                img[y0 : y0 + k, x0 : x0 + k] += spots[m]
            else:  # clipped at the image border
                ys, xs = slice(max(y0, 0), min(y0 + k, h)), slice(max(x0, 0), min(x0 + k, w))
                img[ys, xs] += spots[m, ys.start - y0 : ys.stop - y0, xs.start - x0 : xs.stop - x0]

    # --- a frame ----------------------------------------------------------------------

    _BLOCK = 32  # frames whose marker paths are computed together (vectorised)

    def _paths(self, index: int) -> np.ndarray:
        """(n_markers, n_samples + 1, 2) px: positions along the exposure, then mid-exposure."""
        k0 = index - index % self._BLOCK
        if getattr(self, "_block_k0", None) != k0:
            n_s = max(self.sensor.blur_samples, 1)
            frac = np.append((np.arange(n_s) + 0.5) / n_s, 0.5)
            starts = self.frame_starts(k0 + np.arange(self._BLOCK))
            times = starts[:, None] + frac[None, :] * self.sensor.exposure_s
            px = self.project_markers(times.ravel())
            self._block = px.reshape(self._BLOCK, n_s + 1, -1, 2).transpose(0, 2, 1, 3)
            self._block_k0 = k0
        return self._block[index - k0]

    def forget_paths(self) -> None:
        """Drop marker paths computed ahead: the scene's future changed (a prompted scene)."""
        self._block_k0 = None

    def render(self, index: int, out: np.ndarray | None = None) -> tuple[np.ndarray, FrameTruth]:
        """Frame ``index``: ``(height, width)`` uint8 image and its :class:`FrameTruth`."""
        s = self.sensor
        rng = np.random.default_rng(self._seed + [index])  # frame k is the same in any order
        start, end = self.exposure(index)
        mid = 0.5 * (start + end)
        both = self._paths(index)
        truth_xy = both[:, -1]
        paths = both[:, :-1]
        visible = np.isfinite(paths).all(axis=(1, 2)) & self.camera.in_image(truth_xy, margin=2.0)
        for markers, t0, t1 in self._occ:
            if t0 <= mid < t1:
                visible[markers] = False
        img = self._work
        bank = self._noise[int(rng.integers(len(self._noise)))]
        dy, dx = rng.integers(self._pad, size=2)
        cv2.add(self._background, bank[dy : dy + self.height, dx : dx + self.width], img)
        if visible.any():
            self._draw_dots(img, np.where(np.isfinite(paths), paths, 0.0), visible, rng)
        frac = self.led_fraction(start, end)
        x, y, w, h = self.led_roi
        # the LED covers the background behind it (the read noise stays)
        level = s.led_off + frac * (s.led_on - s.led_off)
        img[y : y + h, x : x + w] += self._led_mask * (
            level - self._background[y : y + h, x : x + w]
        )
        cv2.max(img, 0.0, dst=img)
        if out is None:
            out = np.empty((self.height, self.width), np.uint8)
        cv2.convertScaleAbs(img, out)  # rounds to nearest and saturates at 255
        jitter = rng.normal(0, self.timing.jitter_s) if self.timing.jitter_s else 0.0
        ts = int(round((mid + self.timing.latency_s + jitter) * 1e9))
        return out, FrameTruth(index, start, end, ts, truth_xy, visible, frac)


class TruthLog:
    """Accumulates :class:`FrameTruth` of delivered frames; ``save`` writes an ``.npz``."""

    def __init__(self, marker_names: list[str]):
        self.marker_names = list(marker_names)
        self.rows: list[FrameTruth] = []

    def add(self, t: FrameTruth) -> None:
        self.rows.append(t)

    def arrays(self) -> dict[str, np.ndarray]:
        r = self.rows
        return {
            "index": np.array([t.index for t in r], np.int64),
            "exposure_start_s": np.array([t.exposure_start_s for t in r]),
            "exposure_end_s": np.array([t.exposure_end_s for t in r]),
            "timestamp_ns": np.array([t.timestamp_ns for t in r], np.int64),
            "xy": np.array([t.xy for t in r]).reshape(len(r), len(self.marker_names), 2),
            "visible": np.array([t.visible for t in r]).reshape(len(r), len(self.marker_names)),
            "led_fraction": np.array([t.led_fraction for t in r]),
            "marker_names": np.array(self.marker_names),
        }

    def save(self, path) -> None:
        np.savez_compressed(path, **self.arrays())

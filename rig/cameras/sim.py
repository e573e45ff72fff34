"""``sim:`` sources: a virtual camera (:mod:`simulators.virtual_camera`) behind the camera API.

URI: ``sim:speaker?camera=left&seed=0&spm=100&pace=realtime`` with optional
``rig=path/to/camera_model.toml`` (default: the built-in two-camera rig), ``fps``, ``noise``
(read noise, DN), ``latency_ms``, ``jitter_us``, ``rate_ppm``, ``exposure_ms``, and faults:
``drop=12,40`` (frame indices), ``drop_rate``, ``stall_at`` + ``stall_s``, ``disconnect_at``
(seconds after open), ``occlude=3+4@2.0:0.1`` (markers 3 and 4 hidden at 2.0 s for 0.1 s;
several separated by ``;``). Keyword options of ``open_source`` override these and also take
objects: ``camera_model`` (a PinholeCamera), ``scene``, ``faults``, ``t0_ns`` (host time of
the scene's start, so the LED flashes on a virtual metronome's beats), ``truth_path`` (an
``.npz`` written at close), ``prerender`` (render N frames once and replay them, forwards and
backwards with ``loop=pingpong`` (default), or over and over with ``loop=cycle``, which keeps
the LED on the beats when N frames span whole beats: the pipeline without the renderer's
cost, as with a real camera, which costs the host nothing to expose a frame), ``preload_s`` (speech
simulated at open, default none; later speech is simulated in batches when reached, up to
a ~0.3 s pause in a real-time stream: preload what a real-time run needs).

``sim:prompted?...`` is :class:`simulators.prompted_scene.PromptedSpeakerScene`: at rest until
the rig says a take starts, then it says what was prompted. Such a source has ``on_prompt``
(duck-typed by ``rig.daemon``) and takes the options ``prompts`` (a multiprocessing queue the
daemon puts ``(take fields, window_start_ns, window_end_ns, beat_period_ns)`` on; polled before each
frame), ``plan`` (entries simulated at open) and ``scene_truth`` (truth folder).

``trigger`` (an option the rig gives a camera with ``trigger = "external"``): the frame
trigger's schedule, a ``(fps, anchor_us, anchor_ns, ns_per_us)`` tuple (pulse ``k`` rises at
host ``anchor_ns + round((pulse_us(k) - anchor_us) * ns_per_us)``, as
``VirtualMetronome.trigger_schedule`` gives it) or a queue of such tuples (each a new train).
The camera then exposes frame ``j`` from the ``j``-th pulse after it was opened (later trains
go on from the next pulse of theirs), delivers nothing before a train arrives, and reports how
long after its pulse it stamps a frame (``trigger_delay_s``: half the exposure + the latency).

``pace=realtime`` delivers each frame at its timestamp and, like a driver with ``buffers``
buffers (default 10, what the rig asks of a real camera's driver: 33 ms at 300 fps), loses
frames when the reader falls further behind than that (the next
frame then has ``GAP_BEFORE``); ``pace=fast`` delivers immediately
(timestamps stay on the scene clock, running ahead of the wall clock). ``sequence`` is the
frame number, as a driver that exposes it; frames lost to drops or a stall set
``GAP_BEFORE`` on the next frame. A stall makes ``read`` return None (after ``timeout_s``);
a disconnect raises DeviceError.
"""

from __future__ import annotations

import queue
import time

import numpy as np

from visemecap.errors import DeviceError, InputError
from visemecap.frame_rate import NOMINAL_FPS
from visemecap.rig.cameras.v4l2 import DEFAULT_BUFFERS
from visemecap.rig.frames import FrameFlags, FrameRecord, SourceURI
from visemecap.rig.metronome.frame_trigger import FrameTrain

_SCENES = ("speaker", "prompted")


def _parse_occlusions(text: str):
    from visemecap.simulators.virtual_camera import Occlusion

    out = []
    for part in filter(None, text.split(";")):
        try:
            markers, when = part.split("@")
            start, dur = when.split(":")
            # '+' arrives as a space after URL decoding
            ids = tuple(int(m) for m in markers.replace("+", " ").split())
            out.append(Occlusion(ids, float(start), float(dur)))
        except ValueError:
            raise InputError(
                f"sim: occlude={part!r}: expected markers@start:duration, e.g. 3+4@2.0:0.1"
            ) from None
    return out


class TriggerInput:
    """A sim camera's trigger input: the pulse trains it was told of, as host instants.

    Frame ``j`` exposes on pulse ``k0 + j - j0`` of the train that was current when frame
    ``j0`` was next (``k0``: that train's first pulse after it arrived).
    """

    def __init__(self, source):
        self.source = source
        self.segments: list[tuple[int, FrameTrain, int, int, float]] = []

    def _pulse_ns(self, train: FrameTrain, anchor_ns: int, ns_per_us: float, k) -> np.ndarray:
        return anchor_ns + np.rint((train.pulse_us(k) - train.anchor_us) * ns_per_us)

    def poll(self, next_frame: int, now_ns: int) -> bool:
        """Take any new schedule; True when one was added."""
        new = []
        if isinstance(self.source, tuple):
            new, self.source = [self.source], None
        elif self.source is not None:
            while True:
                try:
                    new.append(self.source.get_nowait())
                except (queue.Empty, OSError, ValueError):
                    break
        for fps, anchor_us, anchor_ns, ns_per_us in new:
            train = FrameTrain(int(fps), int(anchor_us))
            # the first pulse at or after now
            k0 = max(0, int(np.ceil((now_ns - anchor_ns) / ns_per_us * fps / 1e6)))
            self.segments.append((next_frame, train, k0, int(anchor_ns), float(ns_per_us)))
        return bool(new)

    def host_ns(self, frames) -> np.ndarray:
        """Host ns of the pulse each frame index (array) exposes on."""
        j = np.asarray(frames, dtype=np.int64)
        out = np.zeros(j.shape, dtype=np.float64)
        for j0, train, k0, anchor_ns, ns_per_us in self.segments:  # later segments win
            sel = j >= j0
            out[sel] = self._pulse_ns(train, anchor_ns, ns_per_us, k0 + j[sel] - j0)
        return out

    def newest_before(self, t_ns: float) -> int:
        """Index of the newest frame whose pulse is at or before host ``t_ns`` (-1: none)."""
        if not self.segments:
            return -1
        j0, train, k0, anchor_ns, ns_per_us = self.segments[-1]
        k = int(np.floor((t_ns - anchor_ns) / ns_per_us * train.fps / 1e6))
        return j0 + k - k0


class SimSource:
    """A virtual camera (see the module docstring)."""

    def __init__(
        self,
        name: str,
        scene="speaker",
        camera: str | int | None = None,
        camera_model=None,
        rig: str | None = None,
        seed: int = 0,
        spm: int = 100,
        preset: str = "female",
        pace: str = "realtime",
        fps: float = NOMINAL_FPS,
        noise: float | None = None,
        latency_ms: float = 1.5,
        jitter_us: float = 50.0,
        rate_ppm: float = 0.0,
        exposure_ms: float = 3.0,
        faults=None,
        t0_ns: int | None = None,
        truth_path: str | None = None,
        prerender: int = 0,
        led_flash_s: float = 0.03,
        preload_s: float = 0.0,
        buffers: int = DEFAULT_BUFFERS,
        prompts=None,
        plan=None,
        scene_truth: str | None = None,
        loop: str = "pingpong",
        trigger=None,
    ):
        from visemecap.simulators import virtual_camera as vc

        if pace not in ("realtime", "fast"):
            raise InputError(f"camera '{name}': pace must be 'realtime' or 'fast', got {pace!r}")
        self.name, self.pace = name, pace
        if camera_model is None:
            if rig is not None:
                from visemecap.calibration.model import load_camera_model

                cams = load_camera_model(rig)
            else:
                cams = vc.default_sim_rig()
            key = camera if camera is not None else name
            try:
                camera_model = cams[int(key)] if str(key).isdigit() else cams.camera(str(key))
            except (KeyError, IndexError, ValueError):
                raise InputError(
                    f"camera '{name}': the sim rig has no camera {key!r}; it has {cams.names}; "
                    "give ?camera=NAME or ?camera=INDEX"
                ) from None
        if isinstance(scene, str):
            if scene not in _SCENES:
                raise InputError(
                    f"camera '{name}': unknown sim scene {scene!r}; known: {list(_SCENES)}"
                )
            if scene == "prompted":
                from visemecap.simulators.prompted_scene import PromptedSpeakerScene

                scene = PromptedSpeakerScene(seed=seed, preset=preset, truth_dir=scene_truth)
            else:
                scene = vc.SpeakerScene(seed=seed, preset=preset, speed_spm=spm)
        self._prompts, self._plan = prompts, list(plan or [])
        if hasattr(scene, "say"):  # a prompted scene: the rig tells it what to say
            if prerender:
                raise InputError(
                    f"camera '{name}': prerender replays frames, so a prompted scene can not use it"
                )
            self.on_prompt = self._on_prompt
        sensor = vc.SensorModel(exposure_s=exposure_ms * 1e-3)
        if noise is not None:
            sensor.noise_sigma = float(noise)
        timing = vc.TimingModel(
            fps=fps, rate_ppm=rate_ppm, latency_s=latency_ms * 1e-3, jitter_s=jitter_us * 1e-6
        )
        self.faults = faults or vc.Faults()
        self.cam = vc.VirtualCamera(
            camera_model, scene, sensor, timing, self.faults, led_flash_s=led_flash_s, seed=seed
        )
        self.width, self.height = self.cam.width, self.cam.height
        self.nominal_fps = float(fps)
        self.led_roi = self.cam.led_roi
        self.truth = vc.TruthLog(scene.marker_names)
        self.truth_path = truth_path
        self._t0_given = t0_ns
        self.prerender = int(prerender)
        if loop not in ("pingpong", "cycle"):
            raise InputError(f"camera '{name}': loop must be 'pingpong' or 'cycle', got {loop!r}")
        self.loop = loop
        self.preload_s = float(preload_s)
        self.buffers = int(buffers)
        self.overrun_frames = 0
        self._rng = np.random.default_rng([seed, 99])
        self._opened = False
        self.trigger = None if trigger is None else TriggerInput(trigger)
        if self.trigger is not None:
            self.cam.trigger = lambda k: (self.trigger.host_ns(k) - self.t0_ns) * 1e-9

    # --- what a tracker needs to know ---------------------------------------------------

    @property
    def trigger_delay_s(self) -> float:
        """On external trigger: how long after its pulse a frame is stamped, s."""
        return 0.5 * self.cam.sensor.exposure_s + self.cam.timing.latency_s

    @property
    def exposure_s(self) -> float:
        """Exposure time, s (timestamps are at mid-exposure plus the latency)."""
        return float(self.cam.sensor.exposure_s)

    def tracking_config(self):
        """A :class:`~rig.tracking.pipeline.TrackingConfig` for this camera: the face model's
        layout projected through the camera model, and the LED rectangle."""
        from visemecap.rig.tracking.pipeline import TrackingConfig

        return TrackingConfig(
            self.cam.layout_template(),
            list(self.cam.scene.marker_names),
            led_roi=tuple(self.led_roi),
        )

    # --- CameraSource -------------------------------------------------------------------

    def open(self) -> None:
        self.t0_ns = self._t0_given if self._t0_given is not None else time.monotonic_ns()
        self._next = 0
        self._last = -1
        self._stalled_once = False
        self._stalled = False
        self._cache = None
        if hasattr(self.cam.scene, "say"):
            self.cam.scene.t0_ns = self.t0_ns
            self.cam.scene.prepare(self._plan)
            # a shared scene clock started before this camera opened: stream from now on
            # (frames before the open are not "lost", they were never there)
            self._next = max(0, self._newest_exposed(time.monotonic_ns()) + 1)
        if self.preload_s > 0 and hasattr(self.cam.scene, "warm"):
            self.cam.scene.warm(self.preload_s)
        if self.prerender:
            frames = np.empty((self.prerender, self.height, self.width), np.uint8)
            truths = [self.cam.render(k, out=frames[k])[1] for k in range(self.prerender)]
            self._cache = (frames, truths)
        self._opened = True

    def _stamp_ns(self, k: int) -> int:
        start = self.cam.exposure(k)[0]
        return self.t0_ns + int(
            round((start + 0.5 * self.cam.sensor.exposure_s + self.cam.timing.latency_s) * 1e9)
        )

    def _newest_exposed(self, now_ns: int) -> int:
        """Index of the newest frame whose timestamp has passed at ``now_ns``."""
        if self.trigger is not None:
            return self.trigger.newest_before(now_ns - self.trigger_delay_s * 1e9)
        t = (
            (now_ns - self.t0_ns) * 1e-9
            - self.cam.timing.latency_s
            - 0.5 * self.cam.sensor.exposure_s
        )
        return int(np.floor((t - self.cam.phase_s) / self.cam.period_s))

    def _lost(self, k: int) -> bool:
        f = self.faults
        start = self.cam.exposure(k)[0]
        if k in f.drop_frames:
            return True
        if f.stall_at_s is not None and f.stall_at_s <= start < f.stall_at_s + f.stall_s:
            return True
        return f.drop_rate > 0 and self._rng.random() < f.drop_rate

    def read(self, timeout_s: float = 1.0) -> FrameRecord | None:
        if not self._opened:
            raise DeviceError(f"camera '{self.name}': read() before open()")
        f = self.faults
        while self._prompts is not None:  # what the rig prompted since the last frame
            try:
                msg = self._prompts.get_nowait()
            except queue.Empty:
                break
            self.on_prompt(*msg)
        if self.trigger is not None and not self._await_trigger(timeout_s):
            self._stalled = True
            return None
        k = self._next
        if self.pace == "realtime" and self.buffers:
            # a reader that falls behind loses frames as a driver with full buffers does:
            # only the newest `buffers` frames are still there
            newest = self._newest_exposed(time.monotonic_ns())
            if newest - k >= self.buffers:
                self.overrun_frames += newest - self.buffers + 1 - k
                k = newest - self.buffers + 1
        while self._lost(k):
            k += 1
        start = self.cam.exposure(k)[0]
        ts_ns = self._stamp_ns(k)
        if f.disconnect_at_s is not None and start >= f.disconnect_at_s:
            if self.pace == "realtime":
                self._sleep_until(min(ts_ns, time.monotonic_ns() + int(timeout_s * 1e9)))
            raise DeviceError(
                f"camera '{self.name}' (sim) disconnected at {f.disconnect_at_s:.3f} s"
            )
        if self.pace == "realtime":
            if ts_ns - time.monotonic_ns() > timeout_s * 1e9:
                self._sleep_until(time.monotonic_ns() + int(timeout_s * 1e9))
                self._stalled = True
                return None
        elif (
            k - self._next > 0
            and f.stall_at_s is not None
            and not self._stalled_once
            and start >= f.stall_at_s + f.stall_s
            and (k - self._next) * self.cam.period_s >= timeout_s
        ):
            self._stalled_once = self._stalled = True  # fast pace: report the stall once
            return None
        if self._cache is not None:
            n = self.prerender
            if self.loop == "cycle":  # LED flashes stay on the beats if n frames span whole beats
                m = k % n
            else:  # forwards, then backwards: continuous motion
                m = k % (2 * n - 2) if n > 1 else 0
                m = m if m < n else 2 * n - 2 - m
            img, tr = self._cache[0][m], self._cache[1][m]
            from visemecap.simulators.virtual_camera import FrameTruth

            tr = FrameTruth(
                k,
                start,
                start + self.cam.sensor.exposure_s,
                ts_ns - self.t0_ns,
                tr.xy,
                tr.visible,
                tr.led_fraction,
            )
        else:
            img, tr = self.cam.render(k)
        if self.pace == "realtime":  # rendered ahead; delivered when the real one would be
            self._sleep_until(ts_ns)
        self.truth.add(tr)
        flags = FrameFlags.SYNTHETIC
        if self._last >= 0 and k > self._last + 1:
            flags |= FrameFlags.GAP_BEFORE
        if self._stalled:
            flags |= FrameFlags.STALL_BEFORE
            self._stalled = False
        host_ns = self.t0_ns + tr.timestamp_ns if self._cache is None else ts_ns
        self._last, self._next = k, k + 1
        return FrameRecord(self.name, k, host_ns, k, int(flags), img)

    def _on_prompt(
        self, take: dict, window_start_ns: int, window_end_ns: int, beat_period_ns: float
    ) -> None:
        """A take starts (``take``: take_id, kind, item, sequence, repetition, speed_spm as in
        rig.session_file.TakeStart): the prompted scene says it in the window (host ns), the
        LED flashes every ``beat_period_ns`` on the window's grid."""
        s = 1e-9
        self.cam.scene.say(
            take["kind"],
            tuple(take["sequence"]),
            take["speed_spm"],
            (window_start_ns - self.t0_ns) * s,
            window_s=(window_end_ns - window_start_ns) * s,
            item=take["item"],
            repetition=take["repetition"],
            beat_period_s=beat_period_ns * s,
            take_id=take["take_id"],
        )
        self.cam.forget_paths()  # marker paths computed ahead predate the prompt

    def _await_trigger(self, timeout_s: float) -> bool:
        """Take new trigger trains; without any yet, wait for one (False: none came)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self.trigger.poll(self._next, time.monotonic_ns()):
                self.cam.forget_paths()  # exposure times computed ahead have changed
            if self.trigger.segments:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    @staticmethod
    def _sleep_until(t_ns: int) -> None:
        wait = (t_ns - time.monotonic_ns()) * 1e-9
        if wait > 0:
            time.sleep(wait)

    def close(self) -> None:
        if self._opened and self.truth_path:
            self.truth.save(self.truth_path)
        self._opened = False


def from_uri(uri: SourceURI, name: str, **options) -> SimSource:
    from visemecap.simulators.virtual_camera import Faults

    p = uri.params
    kw: dict = {}
    for key, conv in (
        ("seed", int),
        ("spm", int),
        ("fps", float),
        ("noise", float),
        ("latency_ms", float),
        ("jitter_us", float),
        ("rate_ppm", float),
        ("exposure_ms", float),
        ("prerender", int),
        ("led_flash_s", float),
        ("preload_s", float),
        ("buffers", int),
    ):
        if key in p:
            kw[key] = uri.get_int(key) if conv is int else uri.get_float(key)
    for key in ("camera", "rig", "preset", "pace", "loop"):
        if key in p:
            kw[key] = p[key]
    fault_keys = {"drop", "drop_rate", "stall_at", "stall_s", "disconnect_at", "occlude"}
    if fault_keys & set(p):
        try:
            kw["faults"] = Faults(
                drop_frames=tuple(int(x) for x in filter(None, p.get("drop", "").split(","))),
                drop_rate=float(p.get("drop_rate", 0.0)),
                stall_at_s=float(p["stall_at"]) if "stall_at" in p else None,
                stall_s=float(p.get("stall_s", 0.5)),
                disconnect_at_s=float(p["disconnect_at"]) if "disconnect_at" in p else None,
                occlusions=_parse_occlusions(p.get("occlude", "")),
            )
        except ValueError as exc:
            raise InputError(f"camera '{name}': bad sim: fault parameter: {exc}") from None
    known = {
        "seed",
        "spm",
        "fps",
        "noise",
        "latency_ms",
        "jitter_us",
        "rate_ppm",
        "exposure_ms",
        "prerender",
        "led_flash_s",
        "preload_s",
        "buffers",
        "camera",
        "rig",
        "preset",
        "pace",
        "loop",
    } | fault_keys
    unknown = set(p) - known
    if unknown:
        raise InputError(
            f"camera '{name}': unknown sim: parameter(s) {sorted(unknown)}; known: {sorted(known)}"
        )
    kw.update(options)
    return SimSource(name, scene=uri.target or "speaker", **kw)

"""A recorded session as the rig would write it after tracking, without rendering images:
the synthetic speaker's markers projected through a stereo rig, with detection noise, each
camera free-running at its own rate and phase, and each with its own timestamp latency.

It is the fast stand-in for ``rig record`` with virtual cameras when a test or benchmark needs
the 2D data and its truth but not the image pipeline (that is exercised by the camera tests).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from visemecap import __version__
from visemecap.calibration.model import StereoRig
from visemecap.frame_rate import NOMINAL_FPS
from visemecap.rig.session_file import RawSessionWriter, SessionMetadata
from visemecap.simulators.corpus import SimulatedSession, simulate_session


@dataclass(frozen=True)
class CameraTiming:
    fps: float = NOMINAL_FPS
    rate_ppm: float = 0.0  # the camera's real rate differs from nominal by this much
    phase_s: float = 0.0  # first exposure after the take start
    latency_s: float = 0.004  # timestamps run this late (what the LED sync check measures)


DEFAULT_TIMING = (
    CameraTiming(NOMINAL_FPS, 40.0, 0.0011, 0.004),
    CameraTiming(NOMINAL_FPS, -55.0, 0.0023, 0.006),
)


@dataclass
class TrackedSession:
    path: Path
    session: SimulatedSession
    truth_world: dict[str, tuple[np.ndarray, np.ndarray]]  # take -> (times_s, markers world mm)


def write_tracked_session(
    path: Path | str,
    rig: StereoRig,
    speaker: str = "female",
    speed_spm: int = 100,
    *,
    seed: int = 0,
    reps: int = 1,
    items="aNa,oBe",
    plan=("static", "vcv"),
    noise_px: float = 0.1,
    timing: tuple[CameraTiming, CameraTiming] = DEFAULT_TIMING,
    blind_camera_in: str | None = None,
) -> TrackedSession:
    """Simulate a session and write it as a tracked raw session file.

    ``blind_camera_in``: a take id in which camera 1 records no frames (a fault to test).
    """
    path = Path(path)
    session = simulate_session(speaker, speed_spm, seed=seed, reps=reps, items=items, plan=plan)
    names = list(session.takes[0].utterance.speaker.model.marker_names)
    meta = SessionMetadata(
        f"tracked-{speaker}-{speed_spm}-seed{seed}",
        speaker,
        speed_spm,
        "# simulated tracked session\n",
        __version__,
        True,
    )
    rng = np.random.default_rng([seed, 31])
    truth = {}
    with RawSessionWriter.create(path, meta) as w:
        for k, cam in enumerate(rig.cameras):
            w.add_camera(
                cam.name,
                f"sim:tracked?camera={cam.name}",
                cam.size[0],
                cam.size[1],
                timing[k].fps,
                names,
                store_frames=False,
            )
            w.set_sync_offsets(cam.name, timing[k].latency_s * 1e9, 50_000.0)
        wrapped, unwrapped = session.beat_device_us()
        beat_ns = session.beat_host_ns()
        w.append_beats(np.arange(len(beat_ns)), wrapped, unwrapped, beat_ns)
        frame_index = [0, 0]
        for take in session.takes:
            utt = take.utterance
            start_ns, end_ns = session.host_ns(take.start_s), session.host_ns(take.end_s)
            w.begin_take(take.take_start(start_ns))
            world = utt.markers_world
            truth[take.take_id] = (utt.times_s, world)
            for k, cam in enumerate(rig.cameras):
                tm = timing[k]
                period = 1.0 / (tm.fps * (1 + tm.rate_ppm * 1e-6))
                t = np.arange(tm.phase_s, utt.times_s[-1], period)
                if blind_camera_in == take.take_id and k == 1:
                    t = t[:0]
                pts = interp_markers(utt.times_s, world, t)
                px = cam.project(pts) + rng.normal(0.0, noise_px, pts.shape[:2] + (2,))
                px[~cam.in_image(px)] = np.nan
                n = len(t)
                w.append_frames(
                    cam.name,
                    np.arange(frame_index[k], frame_index[k] + n),
                    start_ns + np.round((t + tm.latency_s) * 1e9).astype(np.int64),
                    np.full(n, -1),
                    np.zeros(n, np.uint32),
                    px.astype(np.float32),
                    np.zeros(n, np.float32),
                    None,
                )
                frame_index[k] += n
            w.end_take(take.take_id, "complete", end_ns)
    return TrackedSession(path, session, truth)


def interp_markers(times_s: np.ndarray, markers: np.ndarray, at_s: np.ndarray) -> np.ndarray:
    """Linear interpolation of (n, m, 3) markers sampled at ``times_s`` to ``at_s`` (s);
    instants outside ``times_s`` take the end samples."""
    pos = np.interp(at_s, times_s, np.arange(len(times_s)))
    i0 = np.clip(np.floor(pos).astype(int), 0, len(times_s) - 2)
    f = (pos - i0)[:, None, None]
    return (1 - f) * markers[i0] + f * markers[i0 + 1]

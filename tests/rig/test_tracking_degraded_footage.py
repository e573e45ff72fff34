"""Degraded footage end to end: `file:` replays -> `rig record` -> `toolkit reconstruct` -> PCs.

The virtual speaker is filmed by the two virtual cameras; the frames are then made worse the
way real footage is (sensor noise at render time, a defocus blur, lossy JPEG compression at
quality 40, a lip marker occluded for 0.15 s every 0.7 s, and the top 42 rows cropped away
so the forehead marker sits on the frame's edge and keeps leaving it) and written as MJPG
videos. The rig sees only the videos: `rig layout --template face --calibration` names the
markers on the first frame, `rig record` replays both videos in real time against the
virtual metronome (a static NEUTRAL take, a VCV and a word), `toolkit reconstruct` turns the
takes into PCs.

Truth: the speaker's own noise-free PC curves at each video frame's exposure time (the
video frame numbers stored with the 2D rows map the session's times back to the scene).

Tolerances: every complete take reconstructs; PCs exist in at least 90 % of its frames
(occlusions are bridged or left as gaps, never invented wholesale). The reconstruction's
neutral reference is the NEUTRAL take, and this scene's speaker never stops talking, so the
reference is not the model's neutral: PCs come out offset and PC1 scaled (gain measured
0.68-0.81 over runs). So per take PC1 is compared after one least-squares gain and offset,
the gain must lie in 0.6-1.2, and PC2 after its mean offset; both RMS errors within 5 % of
the take's true PC1 range. The timing and the shape of the curves are what the degraded
2D tracking could spoil, and what is checked.
"""

from __future__ import annotations

import subprocess

import cv2
import numpy as np
import pytest

from tests.rig.dots_video import write_video
from tests.rig_process import one_take_each, rig_record
from visemecap.rig.cli import main as rig_main
from visemecap.toolkit.cli import main as toolkit_main

FPS, SECONDS, CROP = 60.0, 20.0, 42
OCCLUDE = ";".join(f"1@{t:.2f}:0.15" for t in np.arange(0.3, SECONDS, 0.7))


def _render(name: str):
    """Frames, per-frame exposure mid times (scene s) and the speaker's true PCs
    ``(times (n,), pcs (n, 7))`` (the executions the scene rendered, recorded as the scene
    simulates them: executions vary, so simulating the plans again would not give them)."""
    from visemecap.rig.frames import open_source

    src = open_source(
        f"sim:speaker?camera={name}&fps={FPS:g}&pace=fast&seed=0&noise=3&occlude={OCCLUDE}",
        name,
    )
    scene = src.cam.scene
    executed = {}
    speak_many = scene.speaker.speak_many

    def recording(plans):
        utts = speak_many(plans)
        executed.update({id(p): u for p, u in zip(plans, utts)})
        return utts

    scene.speaker.speak_many = recording
    src.open()
    frames = [src.read().image for _ in range(int(SECONDS * FPS))]
    src.close()
    a = src.truth.arrays()
    done = [(executed[id(p)], s) for p, s in zip(scene._plans, scene._starts) if id(p) in executed]
    truth_t = np.concatenate([u.times_s + s for u, s in done])
    truth_pcs = np.concatenate([u.pcs for u, _ in done])
    order = np.argsort(truth_t, kind="stable")
    return (
        frames,
        0.5 * (a["exposure_start_s"] + a["exposure_end_s"]),
        (
            truth_t[order],
            truth_pcs[order],
        ),
    )


def _degrade(img: np.ndarray) -> np.ndarray:
    return cv2.GaussianBlur(img, (0, 0), 0.8)[CROP:]


def _cropped_calibration(path):
    from visemecap.calibration.model import PinholeCamera, StereoRig, save_camera_model
    from visemecap.simulators.virtual_camera import default_sim_rig

    cams = []
    for c in default_sim_rig().cameras:
        m = c.matrix.copy()
        m[1, 2] -= CROP
        cams.append(
            PinholeCamera(
                c.name, (c.size[0], c.size[1] - CROP), m, c.distortions, c.rotation, c.translation
            )
        )
    save_camera_model(StereoRig(cams, {"simulated": True}), path)
    return path


@pytest.fixture(scope="module")
def degraded(tmp_path_factory):
    d = tmp_path_factory.mktemp("degraded")
    times = {}
    for name in ("left", "right"):
        frames, times[name], truth = _render(name)
        write_video(d / f"{name}.avi", (_degrade(f) for f in frames), FPS, "MJPG", quality=40)
    return d, times, truth


def _config(path, d, pace):
    cams = "".join(
        f'[[cameras]]\nname = "{n}"\nuri = "file:{d}/{n}.avi?pace={pace}"\n'
        for n in ("left", "right")
    )
    path.write_text(
        f"""
[rig]
name = "degraded"
simulated = true
[metronome]
port = "sim"
sync_interval_s = 0.1
lock_timeout_s = 15
# about tracking, not the clock: a loose lock, so the takes start early in the replayed
# videos (a 0.5 ms lock on a busy machine can outlast them, and a replay that loops
# restarts each camera's clock on its own)
lock_bound_ms = 5.0
{cams}
[takes]
count_in_beats = 1
vcv_beats = 3
static_beats = 10
word_beats = 6
[recording]
min_free_mb = 1
status_interval_s = 0.5
flush_interval_s = 0.5
"""
    )
    return str(path)


def test_degraded_replays_reconstruct_to_the_speakers_pcs(degraded, tmp_path, capsys):
    from visemecap.rig.session_file import RawSession
    from visemecap.toolkit.analysis_file import AnalysisFile

    d, frame_times, (truth_t, truth_pcs) = degraded
    calib = _cropped_calibration(tmp_path / "calib.toml")
    layouts = tmp_path / "layouts"
    args = [
        "layout",
        "--config",
        _config(tmp_path / "lay.toml", d, "fast"),
        "--calibration",
        str(calib),
        "--seconds",
        "1.0",
        "--out",
        str(layouts),
    ]
    assert rig_main(args) == 0
    session = tmp_path / "s.h5"
    run = subprocess.run(
        rig_record(
            _config(tmp_path / "rec.toml", d, "realtime"),
            str(session),
            "--layout",
            str(layouts),
            *one_take_each(200, "--plan", "all"),
            "--duration",
            str(SECONDS - 1),
        ),
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    analysis = tmp_path / "s.analysis.h5"
    capsys.readouterr()
    assert (
        toolkit_main(
            ["reconstruct", str(session), "--calibration", str(calib), "--out", str(analysis)]
        )
        == 0
    )
    # a replay's LED flashed on the beats of the session it was filmed in, not this one's:
    # no live sync check, and reconstruct says it used the frame times as stamped
    assert capsys.readouterr().out.count("no LED sync check in the session") == 2

    with RawSession.open(session) as raw, AnalysisFile.open(analysis) as ana:
        takes = [t for t in raw.takes if t.status == "complete"]
        assert len(takes) >= 2, [(t.take_id, t.status) for t in raw.takes]
        assert sorted(ana.takes()) == sorted(t.take_id for t in takes)
        report = []
        for take in takes:
            ft = raw.take_frames(take.take_id, "left")
            curves = ana.read_take(take.take_id)
            t_ns = curves.start_ns + np.round(curves.times_s * 1e9)
            # session time -> video frame number (stored with the rows) -> scene time
            frame = np.interp(t_ns, ft.host_ns, ft.index)
            scene_t = np.interp(frame, np.arange(len(frame_times["left"])), frame_times["left"])
            true = np.stack([np.interp(scene_t, truth_t, truth_pcs[:, k]) for k in (0, 1)], 1)
            got = curves.pcs[:, :2]
            ok = np.isfinite(got).all(axis=1)
            assert ok.mean() >= 0.9, f"{take.take_id}: PCs in {ok.mean():.0%} of frames"
            span = np.ptp(true[ok, 0])
            # PC1: one gain and offset per take (the reference is a talking face, see the
            # module docstring); PC2: its offset only
            gain, offset = np.polyfit(true[ok, 0], got[ok, 0], 1)
            e1 = got[ok, 0] - (gain * true[ok, 0] + offset)
            e2 = got[ok, 1] - true[ok, 1]
            e2 -= e2.mean()
            rms = np.sqrt([np.mean(e1**2), np.mean(e2**2)])
            report.append(
                f"{take.take_id}: PC1 gain {gain:.2f}, PC1/PC2 RMS {rms.round(3)} mm, "
                f"PC1 range {span:.2f} mm"
            )
            assert 0.6 <= gain <= 1.2 and (rms <= 0.05 * span).all(), report[-1]
        print("\n" + "\n".join(report))

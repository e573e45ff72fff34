"""The whole chain on virtual devices: calibration from rendered board views, a real-time
recording of the prompted virtual speaker (real ptys, real capture processes), reconstruction
and labelling, checked against what the speaker really did.

Tolerances (stated, and why):

* calibration: focal lengths within 1 %, principal points within 4 px, baseline within 1 %,
  relative rotation within 0.3 deg of the virtual cameras' rig, and the face's markers as the
  true cameras see them triangulate through the calibration with reprojection errors below
  0.5 px and distances between them within 0.5 mm of the truth (the field of view is narrow,
  so distortion coefficients and principal points are poorly determined one by one; the
  triangulated face is what matters);
* PC curves: PC1 RMS (after removing its mean offset: the neutral reference is the speaker's
  own face, not the model's) within 5 % of the take's true PC1 range;
* label instants: median error of the visible visemes within 2 frames at the camera rate;
* the LED: each camera's flash onsets match the virtual metronome's beats with the camera's
  latency (1.5 ms) within half a frame.

The machine is shared, so real-time capture drops frames under load: drops are tolerated and
printed; the test fails only when the chain breaks (a take missing, too few frames to say
anything, numbers outside the tolerances on the frames that were captured).
"""

from __future__ import annotations

import os
import subprocess
import time

import numpy as np

from tests.rig_process import one_take_each, rig_record
from visemecap.calibration.model import load_camera_model, rotation_angle_deg
from visemecap.rig.session_file import RawSession
from visemecap.rig.sync_check import sync_offset
from visemecap.simulators.prompted_scene import load_truth
from visemecap.toolkit.cli import main as toolkit_main
from visemecap.toolkit.demo import (
    compare_with_truth,
    sim_rig_in_first_camera_frame,
    write_board_views,
)
from visemecap.toolkit.reconstruction.triangulation import triangulate_pair

FPS = 60.0
SPEED = 250


def _calibrate(tmp_path) -> float:
    t0 = time.perf_counter()
    left, right = write_board_views(tmp_path / "views", n_views=12, supersample=2)
    calib = tmp_path / "rig.toml"
    assert (
        toolkit_main(
            [
                "calibration",
                "solve",
                "--board",
                "aprilgrid_6x5_30mm",
                "--left",
                left,
                "--right",
                right,
                "--out",
                str(calib),
                "--min-views",
                "8",
            ]
        )
        == 0
    )
    got, true = load_camera_model(calib), sim_rig_in_first_camera_frame()
    for g, t in zip(got.cameras, true.cameras):
        np.testing.assert_allclose(np.diag(g.matrix)[:2], np.diag(t.matrix)[:2], rtol=0.01)
        np.testing.assert_allclose(g.matrix[:2, 2], t.matrix[:2, 2], atol=4.0)
    assert abs(got.baseline_mm() - true.baseline_mm()) < 0.01 * true.baseline_mm()
    r_got, _ = got.relative_pose()
    r_true, _ = true.relative_pose()
    assert rotation_angle_deg(r_got @ r_true.T) < 0.3
    # the face the rig is for: its markers, seen by the true cameras, triangulate through the
    # calibration to the same shape (the calibration's frame may turn a little with cy)
    from visemecap.face_model import load_default_face_model
    from visemecap.simulators.virtual_camera import default_sim_rig

    m = load_default_face_model()
    face = m.markers_from_vertices(m.neutral)
    cam0 = default_sim_rig().cameras[0].extrinsic
    pts = face @ cam0[:3, :3].T + cam0[:3, 3]  # world -> first camera frame
    seen = np.stack([c.project(pts) for c in true.cameras])
    back = triangulate_pair(got, seen[0], seen[1], max_reprojection_px=np.inf).points
    for k, c in enumerate(got.cameras):
        assert np.abs(c.project(back) - seen[k]).max() < 0.5  # px
    dist = lambda p: np.linalg.norm(p[:, None] - p[None], axis=-1)  # noqa: E731
    assert np.abs(dist(back) - dist(pts)).max() < 0.5  # mm, over a ~120 mm face
    return time.perf_counter() - t0


def _record(tmp_path, session) -> subprocess.CompletedProcess:
    uri = f"sim:prompted?fps={FPS:g}&seed=0&camera="
    cmd = rig_record(
        "sim-prompted",
        session,
        "--speaker",
        "e2e",
        *one_take_each(SPEED, "--plan", "all"),
        "--camera",
        uri + "left",
        "--camera",
        uri + "right",
    )
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(
        cmd,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=150,
        env=env,
        cwd=tmp_path,
    )


def test_recording_the_prompted_speaker_recovers_its_instants_and_curves(tmp_path):
    t_cal = _calibrate(tmp_path)

    session = tmp_path / "session.h5"
    t0 = time.perf_counter()
    rec = _record(tmp_path, session)
    t_rec = time.perf_counter() - t0
    assert rec.returncode == 0, rec.stderr[-3000:]
    with RawSession.open(session) as raw:
        takes = {t.take_id: t for t in raw.takes}
        assert sorted(t.kind for t in takes.values()) == ["static", "vcv", "word"]
        assert all(t.status == "complete" for t in takes.values())
        frames = {
            (tid, cam): len(raw.take_frames(tid, cam).host_ns)
            for tid in takes
            for cam in raw.cameras
        }
        expected = {tid: (t.end_ns - t.start_ns) * 1e-9 * FPS for tid, t in takes.items()}
        drops = {cam: int(np.sum(raw.drops(cam).count)) for cam in raw.cameras}
        # the LED flashes on the virtual metronome's beats (from the first take on): each
        # camera's latency (its timestamps lag the exposure by 1.5 ms) within half a frame
        first = min(t.start_ns for t in takes.values())
        last = max(t.end_ns for t in takes.values())
        beats = raw.beats().host_ns
        sync = {}
        for cam in raw.cameras:
            ft = raw.frames(cam, first, last)
            sync[cam] = sync_offset(cam, ft.host_ns, ft.led, beats, exposure_s=0.003)
            assert sync[cam].n_matched >= 5, sync[cam].describe()  # frames drop under load
            assert abs(sync[cam].latency_ns - 1.5e6) < 0.5e9 / FPS, sync[cam].describe()
    truth = load_truth(f"{session}.scene-truth")
    assert set(truth) == set(takes), "the scene was told every take the rig recorded"
    for tid, t in takes.items():  # told the rig's own window, on its beats (within 1 ms)
        assert abs(truth[tid]["window_start_ns"] - t.start_ns) < 1_000_000
    captured = {k: n / expected[k[0]] for k, n in frames.items()}
    # a take whose frames the virtual cameras could not render in time (a busy machine: the
    # rig counts them as lost) is left out of the curve check like one told late
    short = {tid for (tid, _cam), f in captured.items() if f < 0.9}
    print(
        f"\ncalibration {t_cal:.0f} s, recording {t_rec:.0f} s; frames captured per take "
        f"and camera (fraction of nominal): "
        + ", ".join(f"{tid}/{cam} {f:.0%}" for (tid, cam), f in captured.items())
        + f"; drops {drops}; LED sync {[r.describe() for r in sync.values()]}"
        + f"; told late: {[k for k, v in truth.items() if v['late']]}"
        + f"; under 90 % of their frames: {sorted(short)}"
    )
    assert min(captured.values()) > 0.25, "too few frames to check anything (machine overloaded?)"

    analysis = tmp_path / "session.analysis.h5"
    assert (
        toolkit_main(
            [
                "reconstruct",
                str(session),
                "--calibration",
                str(tmp_path / "rig.toml"),
                "--out",
                str(analysis),
            ]
        )
        == 0
    )
    toolkit_main(
        ["labels", "auto", str(analysis)]
    )  # a take the labeller flags is reported, not fatal

    cmp = compare_with_truth(analysis, session.with_name(session.name + ".scene-truth"))
    errors, rms = cmp["label_errors_s"], cmp["pc1_rms_mm"]
    frac = {k: rms[k] / cmp["pc1_range_mm"][k] for k in rms}
    print(
        f"label errors (ms): {np.round(errors * 1e3, 1)}; PC1 RMS / range: "
        + ", ".join(f"{k} {v:.3f} mm ({frac[k]:.1%})" for k, v in rms.items())
        + f"; not labelled: {cmp['unlabelled']}"
    )
    moving = [  # at least one must remain
        k for k in takes if takes[k].kind != "static" and k not in cmp["late"] and k not in short
    ]
    assert moving and set(moving) <= set(rms), "every moving take has PC curves to compare"
    assert max(frac.values()) < 0.05
    assert len(errors) >= 5, f"only {len(errors)} visible visemes labelled"
    assert np.median(errors) < 2.0 / FPS

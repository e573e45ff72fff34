"""Reconstruction stages against the synthetic speaker's 3D and PC truth."""

import cv2
import numpy as np
import pytest

from visemecap.calibration.model import PinholeCamera, StereoRig
from visemecap.corpus import load_corpus
from visemecap.errors import InputError
from visemecap.simulators.speaker import SyntheticSpeaker
from visemecap.simulators.tracked_session import interp_markers
from visemecap.simulators.virtual_camera import default_sim_rig
from visemecap.toolkit.reconstruction.cleaning import clean, fill_gaps
from visemecap.toolkit.reconstruction.head import align_head
from visemecap.toolkit.reconstruction.mapping import FaceMapping
from visemecap.toolkit.reconstruction.pipeline import (
    CameraTracks,
    ReconstructionSettings,
    head_reference,
    map_take,
    marker_indices,
    triangulate_take,
)
from visemecap.toolkit.reconstruction.temporal import resample_tracks
from visemecap.toolkit.reconstruction.triangulation import triangulate_pair
from visemecap.toolkit.reconstruction.undistortion import undistort_normalised

FPS = 300.0


@pytest.fixture(scope="module")
def scene():
    sp = SyntheticSpeaker("male", seed=2)
    c = load_corpus()
    return sp, sp.speak_static("NEUTRAL"), sp.speak_vcv(c.item("oFa"), 100, 1), default_sim_rig()


def _tracks(rig, utt, noise_px, rng, shift_s=0.0, cam=0):
    """2D tracks of one camera, optionally sampled ``shift_s`` later (free-running cameras)."""
    t = utt.times_s + shift_s
    pts = interp_markers(utt.times_s, utt.markers_world, t)
    px = rig[cam].project(pts) + rng.normal(0, noise_px, pts.shape[:2] + (2,))
    return (np.round(t * 1e9).astype(np.int64) + 10**12), px


def test_triangulation_is_accurate_and_rejects_outliers(scene):
    _, _, utt, rig = scene
    rng = np.random.default_rng(0)
    truth = utt.markers_world
    px0 = rig[0].project(truth) + rng.normal(0, 0.1, truth.shape[:2] + (2,))
    px1 = rig[1].project(truth) + rng.normal(0, 0.1, truth.shape[:2] + (2,))
    px1[5, 3] += 25.0  # a mislabelled detection
    tri = triangulate_pair(rig, px0, px1, max_reprojection_px=2.0)
    err = np.linalg.norm(tri.points - truth, axis=2)
    assert np.nanmedian(err) < 0.2  # mm, at 0.1 px noise
    assert tri.rejected[5, 3] and tri.rejected.sum() == 1 and np.isnan(tri.points[5, 3]).all()
    assert np.nanmedian(tri.reprojection_px) < 0.2


def test_triangulation_is_exact_through_strong_distortion_and_matches_opencv():
    """Noise-free points through a 12-coefficient distortion come back to 1e-6 mm; the linear
    solution is OpenCV's (cv2.triangulatePoints on the same normalised coordinates); a point
    one camera did not see is NaN."""
    K = np.array([[610.0, 0.0, 255.5], [0.0, 605.0, 190.25], [0.0, 0.0, 1.0]])
    d = [-0.21, 0.11, 0.0012, -0.0008, -0.02, 0.01, 0.002, 0.003, 0.001, -0.0005, 0.0007, 0.0002]
    left = PinholeCamera("left", (512, 384), K, d, [0.05, -0.1, 0.02], [-60.0, 4.0, 12.0])
    right = PinholeCamera("right", (512, 384), K, d, [0.0, 0.2, 0.0], [-130.0, 0, 10])
    rig = StereoRig([left, right])
    rng = np.random.default_rng(3)
    X = np.column_stack(
        [rng.uniform(-50, 50, 30), rng.uniform(-40, 40, 30), rng.uniform(450, 600, 30)]
    )
    px0, px1 = left.project(X), right.project(X)
    px1[0] = np.nan
    tri = triangulate_pair(rig, px0, px1)
    np.testing.assert_allclose(tri.points[1:], X[1:], atol=1e-6)
    assert np.isnan(tri.points[0]).all() and not tri.rejected.any()
    assert np.nanmax(tri.reprojection_px) < 1e-6
    n0, n1 = left.undistort_points(px0[1:]), right.undistort_points(px1[1:])
    h = cv2.triangulatePoints(left.extrinsic[:3], right.extrinsic[:3], n0.T, n1.T)
    np.testing.assert_allclose(tri.points[1:], (h[:3] / h[3]).T, atol=1e-9)


def _brown_conrady_rig():
    """Two cameras with the five-coefficient model, tangential terms included."""
    K = np.array([[980.0, 0.0, 260.0], [0.0, 975.0, 188.0], [0.0, 0.0, 1.0]])
    d = [-0.18, 0.09, 0.0011, -0.0007, -0.015]
    left = PinholeCamera("left", (512, 384), K, d, [0.05, -0.1, 0.02], [-60.0, 4.0, 12.0])
    right = PinholeCamera("right", (512, 384), K, d, [0.0, 0.2, 0.0], [-130.0, 0, 10])
    return StereoRig([left, right])


def test_newton_undistortion_matches_opencv():
    """The vectorised Newton undistortion returns cv2.undistortPoints' normalised coordinates
    (1e-12 px stopping rule) to 1e-12, over the whole image."""
    rig = _brown_conrady_rig()
    rng = np.random.default_rng(5)
    px = rng.uniform([0, 0], [512, 384], (20_000, 2))
    got = undistort_normalised(rig[0], px)
    ref = cv2.undistortPoints(
        px.reshape(-1, 1, 2),
        rig[0].matrix,
        rig[0].distortions,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12),
    ).reshape(-1, 2)
    np.testing.assert_allclose(got.T, ref, rtol=0, atol=1e-12)


def test_triangulation_matches_independent_solutions_on_many_points():
    """Over many blocks, with unseen points mixed in. Noise-free: every point is OpenCV's
    (cv2.undistortPoints then cv2.triangulatePoints) to 1e-9 mm. With 0.3 px noise: every point
    is the least-squares solution of its four DLT equations computed by an SVD pseudo-inverse
    (numpy.linalg.pinv) from OpenCV's undistorted coordinates, to 1e-9 mm, and the reprojection
    error is the residual of OpenCV's projection of that point."""
    rig = _brown_conrady_rig()
    rng = np.random.default_rng(6)
    n = 40_000
    X = np.column_stack(
        [rng.uniform(-60, 60, n), rng.uniform(-50, 50, n), rng.uniform(400, 700, n)]
    )
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    e0, e1 = rig[0].extrinsic[:3], rig[1].extrinsic[:3]

    def opencv_normalised(cam, px):
        return cv2.undistortPoints(px.reshape(-1, 1, 2), cam.matrix, cam.distortions, criteria=crit)

    clean0, clean1 = rig[0].project(X), rig[1].project(X)
    tri = triangulate_pair(rig, clean0, clean1)
    h = cv2.triangulatePoints(
        e0, e1, opencv_normalised(rig[0], clean0), opencv_normalised(rig[1], clean1)
    )
    np.testing.assert_allclose(tri.points, (h[:3] / h[3]).T, rtol=0, atol=1e-9)
    np.testing.assert_allclose(tri.points, X, rtol=0, atol=1e-6)

    px0 = clean0 + rng.normal(0, 0.3, (n, 2))
    px1 = clean1 + rng.normal(0, 0.3, (n, 2))
    px0[::37] = np.nan
    px1[5::41, 1] = np.inf
    tri = triangulate_pair(rig, px0, px1, max_reprojection_px=np.inf)
    seen = np.isfinite(px0).all(1) & np.isfinite(px1).all(1)
    assert np.isnan(tri.points[~seen]).all() and np.isnan(tri.reprojection_px[~seen]).all()
    n0 = opencv_normalised(rig[0], px0[seen]).reshape(-1, 2)
    n1 = opencv_normalised(rig[1], px1[seen]).reshape(-1, 2)
    rows = np.concatenate(
        [q[:, k, None] * e[2] - e[k] for e, q in ((e0, n0), (e1, n1)) for k in (0, 1)], axis=1
    ).reshape(-1, 4, 4)  # (points, equations, [X Y Z 1] coefficients)
    ref = np.einsum("nij,nj->ni", np.linalg.pinv(rows[:, :, :3]), -rows[:, :, 3])
    np.testing.assert_allclose(tri.points[seen], ref, rtol=0, atol=1e-9)
    sq = 0.0
    for cam, q in ((rig[0], n0), (rig[1], n1)):
        back = cv2.projectPoints(ref, cam.rotation, cam.translation, np.eye(3), None)[0]
        d = back.reshape(-1, 2) - q
        sq = sq + (cam.matrix[0, 0] * d[:, 0]) ** 2 + (cam.matrix[1, 1] * d[:, 1]) ** 2
    np.testing.assert_allclose(tri.reprojection_px[seen], np.sqrt(0.5 * sq), rtol=1e-6)


def test_resampling_aligns_free_running_cameras(scene):
    _, _, utt, rig = scene
    rng = np.random.default_rng(1)
    t0, px0 = _tracks(rig, utt, 0.0, rng)
    t1, px1 = _tracks(rig, utt, 0.0, rng, shift_s=0.4 / FPS, cam=1)  # 0.4 frame late
    at = resample_tracks(t1, px1, t0, max_gap_s=1.5 / FPS)
    truth = rig[1].project(utt.markers_world)
    inner = slice(2, -2)
    assert (
        np.nanmax(np.abs(at[inner] - truth[inner])) < 0.15
    )  # px: linear over 1/300 s, fastest closure
    assert np.isnan(at[0]).all()  # before the first sample of camera 1: no extrapolation
    gappy = np.delete(np.arange(len(t1)), np.arange(100, 104))
    at = resample_tracks(t1[gappy], px1[gappy], t0, max_gap_s=1.5 / FPS)
    assert np.isnan(at[101:103]).all() and np.isfinite(at[98]).all()


def test_cleaning_fills_short_gaps_and_flags_long_ones():
    t = np.arange(200) / FPS
    p = np.stack([np.sin(2 * np.pi * 2 * t), np.cos(t), t], 1)[:, None, :].repeat(2, 1) * 10
    q = p.copy()
    q[50:55, 0] = np.nan  # short
    q[100:140, 1] = np.nan  # long
    q[160, 0] += 20.0  # spike
    out, missing, report = clean(q, FPS, max_gap_frames=10, spike_mm=3.0)
    assert np.abs(out[50:55, 0] - p[50:55, 0]).max() < 0.1  # linear chord error bound ~0.08 mm
    assert missing[100:140, 1].all() and report.long_gaps == 1 and report.gap_samples_left == 40
    assert report.spikes_removed == 1 and np.abs(out[160, 0] - p[160, 0]).max() < 0.05
    _, missing, filled = fill_gaps(q[:, :1], 3)
    assert missing[50:55, 0].all() and filled == 0


def test_head_alignment_removes_rigid_motion(scene):
    sp, _, utt, _ = scene
    n = sp.model.n_mesh_markers
    rigid = np.arange(n, n + len(sp.model.rigid_marker_names))
    al = align_head(utt.markers_world, rigid, utt.markers_head[0, n:])
    np.testing.assert_allclose(al.aligned, utt.markers_head, atol=1e-6)
    assert np.nanmax(al.residual_mm) < 1e-6
    broken = utt.markers_world.copy()
    broken[10, n : n + 2] = np.nan  # only two rigid markers left: cannot align
    al = align_head(broken, rigid, utt.markers_head[0, n:])
    assert not al.aligned_ok[10] and al.aligned_ok[11] and np.isnan(al.aligned[10]).all()


@pytest.mark.parametrize("method,tol", [("lsq", 0.03), ("mesh", 0.3)])
def test_mapping_recovers_pc_truth_from_exact_markers(scene, method, tol):
    sp, neutral, utt, _ = scene
    n = sp.model.n_mesh_markers
    fm = FaceMapping.fit(sp.model, neutral.markers_head[:, :n].mean(0), method=method)
    pcs = fm.pcs(utt.markers_head[:, :n])
    rms = np.sqrt(np.mean((pcs - utt.pcs) ** 2, axis=0))
    assert rms.max() < tol  # mm per PC (male face is 6 % larger than the model)
    some = utt.markers_head[:, :n].copy()
    some[:, :5] = np.nan
    partial = fm.pcs(some)
    assert np.isfinite(partial).all() if method == "lsq" else np.isnan(partial).all()


def test_whole_take_from_2d_tracks(scene):
    sp, neutral, utt, rig = scene
    rng = np.random.default_rng(3)
    names = list(sp.model.marker_names)
    mesh_idx, rigid_idx = marker_indices(names, sp.model)
    settings = ReconstructionSettings()

    def points(u):
        t0, a = _tracks(rig, u, 0.1, rng)
        t1, b = _tracks(rig, u, 0.1, rng, shift_s=0.3 / FPS, cam=1)
        return triangulate_take(rig, (CameraTracks(t0, a), CameraTracks(t1, b)), settings)

    ref = head_reference(points(neutral).points, rigid_idx, mesh_idx)
    fm = FaceMapping.fit(sp.model, ref.neutral_mesh_markers)
    res = map_take(points(utt), ref, fm, mesh_idx, rigid_idx)
    ok = np.isfinite(res.pcs).all(axis=1)
    assert ok.mean() > 0.98
    rms = np.sqrt(np.mean((res.pcs[ok] - utt.pcs[ok]) ** 2, axis=0))
    assert rms[0] < 0.15 and rms.max() < 0.4  # mm, with 0.1 px noise and unsynchronised cameras
    assert res.quality["points_rejected_reprojection"] == 0
    with pytest.raises(InputError, match="lack"):
        marker_indices(names[:-1], sp.model)
    with pytest.raises(InputError, match="camera 1 recorded no frames"):
        triangulate_take(
            rig,
            (
                CameraTracks(np.arange(3), np.zeros((3, 29, 2))),
                CameraTracks(np.zeros(0, np.int64), np.zeros((0, 29, 2))),
            ),
            settings,
        )

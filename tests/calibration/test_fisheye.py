"""Fisheye lenses: calibrate rendered fisheye views, write, read back, check the projection
against ``cv2.fisheye.projectPoints``, triangulate; Anipose's ``fisheye = true``; unknown
camera keys refused."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from visemecap.calibration.boards import load_board
from visemecap.calibration.detect import BoardDetector
from visemecap.calibration.model import (
    PinholeCamera,
    StereoRig,
    load_camera_model,
    save_camera_model,
)
from visemecap.calibration.solve import SolveOptions, calibrate_rig, project_numpy
from visemecap.errors import ConfigError
from visemecap.simulators.boards import (
    BoardRenderer,
    RenderSettings,
    random_poses,
    true_corners,
)
from visemecap.toolkit.cli import main
from visemecap.toolkit.reconstruction.triangulation import triangulate_pair

SIZE = (512, 384)


def fisheye_rig() -> StereoRig:
    """Two 512 x 384 fisheye cameras (equidistant, ~150 deg across), 100 mm apart."""
    left = PinholeCamera(
        "left",
        SIZE,
        [[190.0, 0, 257.3], [0, 189.4, 190.2], [0, 0, 1]],
        [0.03, -0.012, 0.004, -0.0008],
        fisheye=True,
    )
    R = cv2.Rodrigues(np.radians([0.4, -5.0, 0.6]))[0]
    right = PinholeCamera(
        "right",
        SIZE,
        [[193.0, 0, 254.1], [0, 192.6, 193.0], [0, 0, 1]],
        [0.025, -0.01, 0.003, -0.0006],
        cv2.Rodrigues(R)[0].ravel(),
        -R @ np.array([100.0, 1.0, -1.5]),
        fisheye=True,
    )
    return StereoRig([left, right])


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    truth = fisheye_rig()
    board = load_board("charuco_9x6_25mm")
    rng = np.random.default_rng(8)
    poses = random_poses(
        board, truth, 24, rng, distance_mm=(100.0, 200.0), max_tilt_deg=40, partial_fraction=0.2
    )
    renderer = BoardRenderer(board, truth, RenderSettings(supersample=2, texture_px_per_mm=6.0))
    detector = BoardDetector(board)
    views = [[detector.detect(im) for im in pair] for pair in renderer.render_pairs(poses, rng)]
    result = calibrate_rig(
        board, views, truth.names, [SIZE, SIZE], SolveOptions(camera_model="fisheye", refine=True)
    )
    path = save_camera_model(result.rig, tmp_path_factory.mktemp("fish") / "calib.toml")
    return truth, board, poses, result, path


def test_fisheye_calibration_recovers_the_lenses(solved):
    truth, _, _, result, _ = solved
    assert result.rms_px < 0.3 and "cv2.fisheye.calibrate" in result.rig.metadata.get(
        "method", result.method
    )
    for est, true in zip(result.rig.cameras, truth.cameras):
        assert est.fisheye
        np.testing.assert_allclose(np.diag(est.matrix)[:2], np.diag(true.matrix)[:2], rtol=0.005)
        np.testing.assert_allclose(est.matrix[:2, 2], true.matrix[:2, 2], atol=1.5)
    assert result.rig.baseline_mm() == pytest.approx(truth.baseline_mm(), abs=0.5)


def test_fisheye_file_round_trip_projects_like_cv2_fisheye(solved):
    truth, board, poses, result, path = solved
    text = path.read_text()
    assert text.count("fisheye = true") == 2
    back = load_camera_model(path)
    for est, cam in zip(result.rig.cameras, back.cameras):
        assert cam.fisheye and cam.distortions.size == 4
        np.testing.assert_array_equal(cam.matrix, est.matrix)
        np.testing.assert_array_equal(cam.distortions, est.distortions)
    # Board corners in world (left camera) frame: our projection is cv2.fisheye's, and close to
    # the true lens everywhere the board was seen.
    world = np.concatenate([board.points @ p[:3, :3].T + p[:3, 3] for p in poses])
    for cam, true in zip(back.cameras, truth.cameras):
        ref, _ = cv2.fisheye.projectPoints(
            world.reshape(-1, 1, 3), cam.rotation, cam.translation, cam.matrix, cam.distortions
        )
        ours = cam.project(world)
        front = cam.to_camera(world)[:, 2] > 0  # we return NaN behind the camera
        assert front.mean() > 0.9 and np.isnan(ours[~front]).all()
        np.testing.assert_allclose(ours[front], ref.reshape(-1, 2)[front], atol=1e-9)
        seen = true.in_image(true.project(world), 5) & front
        err = np.linalg.norm(ours[seen] - true.project(world)[seen], axis=1)
        assert np.percentile(err, 95) < 0.5
        # The bundle adjustment's vectorised fisheye projection is the same function.
        Xc = cam.to_camera(world)
        intr = np.r_[np.diag(cam.matrix)[:2], cam.matrix[:2, 2], cam.distortions]
        np.testing.assert_allclose(project_numpy(Xc, intr, True)[front], ours[front], atol=1e-8)
        # Undistortion inverts the projection.
        np.testing.assert_allclose(
            cam.undistort_points(ours[seen]), Xc[seen, :2] / Xc[seen, 2:], atol=1e-8
        )


def test_triangulation_through_fisheye_lenses(solved):
    truth, board, poses, _, path = solved
    rig = load_camera_model(path)
    errs = []
    for pose in poses:
        ids0, px0 = true_corners(board, truth[0], pose)
        ids1, px1 = true_corners(board, truth[1], pose)
        common, i0, i1 = np.intersect1d(ids0, ids1, return_indices=True)
        if common.size == 0:
            continue
        tri = triangulate_pair(rig, px0[i0], px1[i1])
        world = board.points[common] @ pose[:3, :3].T + pose[:3, 3]
        assert not tri.rejected.any()  # residuals in distorted px stay small at the periphery
        errs.append(np.linalg.norm(tri.points - world, axis=1))
    errs = np.concatenate(errs)
    assert errs.size > 200 and np.median(errs) < 0.5 and errs.max() < 2.0  # mm


def _anipose_text(fisheye_line: str, dist: str, extra: str = "") -> str:
    cam = (
        '[cam_0]\nname = "A"\nsize = [1280, 1024]\n'
        "matrix = [[400.0, 0.0, 640.0], [0.0, 400.0, 512.0], [0.0, 0.0, 1.0]]\n"
        f"distortions = {dist}\nrotation = [0.0, 0.0, 0.0]\ntranslation = [0.0, 0.0, 0.0]\n"
        f"{fisheye_line}{extra}\n[metadata]\nadjusted = false\n"
    )
    return cam


def test_anipose_fisheye_file_is_read_as_fisheye(tmp_path):
    p = tmp_path / "anipose.toml"
    p.write_text(_anipose_text("fisheye = true\n", "[0.05, -0.01, 0.002, 0.0]"))
    cam = load_camera_model(p)[0]
    assert cam.fisheye and cam.model == "fisheye"
    X = np.array([[300.0, -200.0, 250.0]])
    ref, _ = cv2.fisheye.projectPoints(
        X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.matrix, cam.distortions
    )
    np.testing.assert_allclose(cam.project(X), ref.reshape(-1, 2), atol=1e-9)
    pinhole, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.matrix, np.zeros(5))
    assert np.linalg.norm(cam.project(X) - pinhole.reshape(-1, 2)) > 50  # it matters


@pytest.mark.parametrize(
    "text, key",
    [
        (_anipose_text("fisheye = true\n", "[0.05, -0.01, 0.002, 0.0, 0.0]"), "cam_0.distortions"),
        (_anipose_text("fisheye = 1\n", "[0.05, -0.01, 0.002, 0.0]"), "cam_0.fisheye"),
        (
            _anipose_text("", "[0.05, -0.01, 0.0, 0.0, 0.0]", "omnidir_xi = 1.2\n"),
            "cam_0.omnidir_xi",
        ),
    ],
)
def test_camera_file_with_a_key_we_do_not_understand_is_refused(tmp_path, capsys, text, key):
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_camera_model(p)
    assert e.value.key == key
    assert main(["calibration", "report", str(p), "--png", str(tmp_path / "c.png")]) == 3
    assert key in capsys.readouterr().err
    assert not (tmp_path / "c.png").exists()  # nothing written from a half-read file

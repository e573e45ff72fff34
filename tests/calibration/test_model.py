"""Camera model: projection against a hand computation, undistortion, file round trip."""

import numpy as np
import pytest

from visemecap.calibration.model import (
    PinholeCamera,
    StereoRig,
    load_camera_model,
    rotation_angle_deg,
    save_camera_model,
)
from visemecap.errors import ConfigError, InputError


def hand_project(X, K, d, rvec, t):
    """The OpenCV camera model written out term by term (no tilt)."""
    import cv2

    R = cv2.Rodrigues(np.asarray(rvec, float))[0]
    Xc = X @ R.T + t
    x, y = Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2]
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d[:12]
    r2 = x * x + y * y
    radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r2**2
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r2**2
    return np.stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)


@pytest.fixture
def camera():
    K = np.array([[610.0, 0.0, 255.5], [0.0, 605.0, 190.25], [0.0, 0.0, 1.0]])
    d = np.array(
        [-0.21, 0.11, 0.0012, -0.0008, -0.02, 0.01, 0.002, 0.003, 0.001, -0.0005, 0.0007, 0.0002]
    )
    return PinholeCamera(
        "left", (512, 384), K, d, rotation=[0.05, -0.1, 0.02], translation=[-60.0, 4.0, 12.0]
    )


def test_project_matches_hand_computation_of_full_opencv_model(camera):
    rng = np.random.default_rng(1)
    X = np.column_stack(
        [rng.uniform(-80, 80, 50), rng.uniform(-60, 60, 50), rng.uniform(400, 700, 50)]
    )
    got = camera.project(X)
    want = hand_project(X, camera.matrix, camera.distortions, camera.rotation, camera.translation)
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_project_simple_pinhole_by_hand():
    cam = PinholeCamera("c", (640, 480), [[500, 0, 320], [0, 500, 240], [0, 0, 1]])
    # A point 1000 mm ahead and 100 mm right lands 50 px right of the principal point.
    np.testing.assert_allclose(cam.project(np.array([[100.0, -20.0, 1000.0]])), [[370.0, 230.0]])


def test_project_marks_points_behind_camera_nan(camera):
    px = camera.project(np.array([[0.0, 0.0, 500.0], [0.0, 0.0, -500.0]]))
    assert np.isfinite(px[0]).all() and np.isnan(px[1]).all()


def test_undistort_inverts_project(camera):
    rng = np.random.default_rng(2)
    X = np.column_stack(
        [rng.uniform(-150, 150, 40), rng.uniform(-110, 110, 40), np.full(40, 500.0)]
    )
    px = camera.project(X)
    Xc = camera.to_camera(X)
    norm = camera.undistort_points(px)
    np.testing.assert_allclose(norm, Xc[:, :2] / Xc[:, 2:], atol=1e-9)
    und_px = camera.undistort_points(px, pixels=True)
    ideal = (camera.matrix @ (Xc / Xc[:, 2:]).T).T[:, :2]
    np.testing.assert_allclose(und_px, ideal, atol=1e-6)
    assert np.isnan(camera.undistort_points(np.array([[np.nan, 1.0]]))).all()


def test_round_trip_keeps_every_value_and_extra_keys(tmp_path, camera):
    right = PinholeCamera(
        "right",
        (512, 384),
        camera.matrix * [[1.01], [1.0], [1.0]],
        np.zeros(5),
        [0.0, 0.1, 0.0],
        [-120.0, 0.0, 5.0],
        extra={"rms_reprojection_error_px": 0.18},
    )
    rig = StereoRig(
        [camera, right],
        {
            "board": "configs/boards/a.toml",
            "date": "2026-12-13T08:00:00Z",
            "rms_reprojection_error_px": 0.2,
            "views": [{"index": 0, "used": True, "rms_px": [0.1, 0.2]}],
        },
    )
    path = save_camera_model(rig, tmp_path / "calib.toml")
    back = load_camera_model(path)
    assert back.names == ["left", "right"]
    for a, b in zip(rig.cameras, back.cameras):
        assert a.size == b.size
        for attr in ("matrix", "distortions", "rotation", "translation"):
            np.testing.assert_array_equal(getattr(a, attr), getattr(b, attr))
    assert back["right"].extra == {"rms_reprojection_error_px": 0.18}
    assert back.metadata["units"] == "mm" and back.metadata["views"][0]["rms_px"] == [0.1, 0.2]
    assert back.metadata["rms_reprojection_error_px"] == 0.2
    assert back.baseline_mm() == pytest.approx(rig.baseline_mm())


def test_reads_a_plain_anipose_file(tmp_path):
    (tmp_path / "anipose.toml").write_text(
        '[cam_0]\n'
        'name = "A"\n'
        'size = [ 1280, 1024,]\n'
        'matrix = [ [ 1000.0, 0.0, 640.0,], [ 0.0, 1000.0, 512.0,], [ 0.0, 0.0, 1.0,],]\n'
        'distortions = [ -0.1, 0.01, 0.0, 0.0, 0.0,]\n'
        'rotation = [ 0.0, 0.0, 0.0,]\n'
        'translation = [ 0.0, 0.0, 0.0,]\n'
        '\n'
        '[cam_1]\n'
        'name = "B"\n'
        'size = [ 1280, 1024,]\n'
        'matrix = [ [ 1000.0, 0.0, 640.0,], [ 0.0, 1000.0, 512.0,], [ 0.0, 0.0, 1.0,],]\n'
        'distortions = [ -0.1, 0.01, 0.0, 0.0, 0.0,]\n'
        'rotation = [ 0.0, 0.5, 0.0,]\n'
        'translation = [ -150.0, 0.0, 20.0,]\n'
        '\n'
        '[metadata]\n'
        'adjusted = false\n'
    )
    rig = load_camera_model(tmp_path / "anipose.toml")
    assert rig.names == ["A", "B"]
    R, t = rig.relative_pose(0, 1)
    assert rotation_angle_deg(R) == pytest.approx(np.degrees(0.5))
    np.testing.assert_allclose(t, [-150.0, 0.0, 20.0])


def test_missing_file_is_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_camera_model(tmp_path / "none.toml")


def test_corrupt_file_is_input_error(tmp_path):
    (tmp_path / "bad.toml").write_bytes(b"[cam_0\x00\xff")
    with pytest.raises(InputError, match="not a valid TOML"):
        load_camera_model(tmp_path / "bad.toml")


@pytest.mark.parametrize(
    "line, key",
    [
        ('matrix = [[1.0, 0.0], [0.0, 1.0]]', "cam_0.matrix"),
        ('distortions = [0.1, 0.2, 0.3]', "cam_0.distortions"),
        ('size = [512.5, 384]', "cam_0.size"),
    ],
)
def test_malformed_camera_names_the_key(tmp_path, line, key):
    good = {
        "name": '"left"',
        "size": "[512, 384]",
        "matrix": "[[500.0, 0.0, 256.0], [0.0, 500.0, 192.0], [0.0, 0.0, 1.0]]",
        "distortions": "[0.0, 0.0, 0.0, 0.0, 0.0]",
    }
    k = line.split(" =")[0]
    good[k] = line.split("= ", 1)[1]
    (tmp_path / "c.toml").write_text("[cam_0]\n" + "".join(f"{a} = {b}\n" for a, b in good.items()))
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_camera_model(tmp_path / "c.toml")

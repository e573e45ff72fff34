"""Calibrations that read as numbers but cannot be a camera rig are refused (exit 3, naming the
camera, the key and what is wrong), whether read from a file or just solved."""

import copy

import numpy as np
import pytest

from visemecap.calibration.model import load_camera_model, save_camera_model
from visemecap.calibration.solve import SolveOptions, calibrate_rig
from visemecap.errors import InputError
from visemecap.simulators.boards import corner_views, default_rig, random_poses
from visemecap.toolkit.cli import main


def _saved(tmp_path, rig, name="calib.toml"):
    return save_camera_model(rig, tmp_path / name)


def _report(path, capsys) -> tuple[int, str]:
    code = main(["calibration", "report", str(path), "--png", str(path.with_suffix(".png"))])
    out = capsys.readouterr()
    return code, out.err


def test_the_reference_rig_passes(tmp_path, capsys):
    path = _saved(tmp_path, default_rig())
    assert len(load_camera_model(path)) == 2
    assert _report(path, capsys)[0] == 0
    # A fisheye seeing 100 degrees from its axis at the image corners is a real lens.
    wide = default_rig()
    for cam in wide.cameras:
        cam.fisheye, cam.distortions = True, np.array([0.02, -0.004, 0.0, 0.0])
        cam.matrix[:2, :2] = np.diag([180.0, 180.0])
    assert len(load_camera_model(_saved(tmp_path, wide, "wide.toml"))) == 2


def _zero_baseline():
    rig = default_rig()
    right = rig.cameras[1]
    right.translation = np.zeros(3)  # optical centre on the left camera's
    return rig, "cam_1.translation", "baseline"


def _huge_distortion():
    rig = default_rig()
    rig.cameras[0].distortions = np.array([1e30, 0.0, 0.0, 0.0, 0.0])
    return rig, "cam_0.distortions", "k1"


def _singular_matrix():
    rig = default_rig()
    rig.cameras[1].matrix = np.array([[560.0, 0.0, 256.0], [0.0, 0.0, 192.0], [0.0, 0.0, 1.0]])
    return rig, "cam_1.matrix", "singular"


def _not_a_camera_matrix():
    rig = default_rig()
    rig.cameras[0].matrix = np.array([[560.0, 0.0, 256.0], [560.0, 0.0, 192.0], [0.0, 0.0, 1.0]])
    return rig, "cam_0.matrix", "matrix"


def _distortion_that_folds_the_image():
    """k1 = -5 on this lens turns the image corners back towards the centre: no lens does that
    within its own image, and undistortion has no answer there."""
    rig = default_rig()
    rig.cameras[1].distortions = np.array([-5.0, 0.0, 0.0, 0.0, 0.0])
    return rig, "cam_1.distortions", "distortion"


def _fisheye_that_folds():
    rig = default_rig()
    for cam in rig.cameras:
        cam.fisheye, cam.distortions = True, np.array([-1.0, 0.0, 0.0, 0.0])
    return rig, "cam_0.distortions", "fisheye"


BAD = [_zero_baseline, _huge_distortion, _singular_matrix, _not_a_camera_matrix]


@pytest.mark.parametrize(
    "make", BAD + [_distortion_that_folds_the_image, _fisheye_that_folds], ids=lambda f: f.__name__
)
def test_unusable_calibration_file_is_refused_naming_the_key(tmp_path, capsys, make):
    rig, key, word = make()
    path = _saved(tmp_path, rig)
    with pytest.raises(InputError) as err:
        load_camera_model(path)
    msg = str(err.value)
    assert f"key '{key}'" in msg and word in msg and str(path) in msg
    code, stderr = _report(path, capsys)
    assert code == 3 and key in stderr and "Traceback" not in stderr
    assert not path.with_suffix(".png").exists()


def test_same_images_for_both_cameras_give_no_usable_rig(truth_rig, aprilgrid):
    """The left camera's views passed as the right camera's too (one video given twice):
    the stereo solve finds the cameras in one place and says so instead of writing a rig."""
    rng = np.random.default_rng(4)
    poses = random_poses(aprilgrid, truth_rig, 16, rng, partial_fraction=0.0)
    views = corner_views(aprilgrid, truth_rig, poses, 0.1, rng)
    twice = [[left, copy.deepcopy(left)] for left, _ in views]
    sizes = [c.size for c in truth_rig.cameras]
    with pytest.raises(InputError, match=r"baseline .* mm.*same camera"):
        calibrate_rig(aprilgrid, twice, truth_rig.names, sizes, SolveOptions(min_views=8))

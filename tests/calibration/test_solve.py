"""Solving against simulated truth: accuracy, outlier rejection, the bundle adjustment's model."""

import cv2
import numpy as np
import pytest

from visemecap.calibration.detect import BoardDetector
from visemecap.calibration.model import rotation_angle_deg
from visemecap.calibration.solve import SolveOptions, calibrate_rig, project_numpy
from visemecap.errors import InputError
from visemecap.simulators.boards import corner_views, random_poses

NAMES, SIZES = ["left", "right"], [(512, 384), (512, 384)]


def _errors(est, truth):
    focal = max(
        abs(est[k].matrix[i, i] / truth[k].matrix[i, i] - 1) * 100
        for k in range(2)
        for i in range(2)
    )
    Re, _ = est.relative_pose()
    Rt, _ = truth.relative_pose()
    return focal, abs(est.baseline_mm() - truth.baseline_mm()), rotation_angle_deg(Re @ Rt.T)


def test_corner_level_capture_meets_the_issue_tolerances(aprilgrid, truth_rig):
    """Issue 4: focal within 0.5 %, baseline within 0.5 mm, rotation within 0.1 deg, RMS < 0.3 px,
    with 0.2 px (per coordinate) corner noise; 60 views, --refine."""
    rng = np.random.default_rng(3)
    views = corner_views(
        aprilgrid, truth_rig, random_poses(aprilgrid, truth_rig, 60, rng), 0.2, rng
    )
    res = calibrate_rig(aprilgrid, views, NAMES, SIZES, SolveOptions(refine=True))
    focal, base, rot = _errors(res.rig, truth_rig)
    assert focal < 0.5 and base < 0.5 and rot < 0.1
    # Noise alone gives sqrt(2) * 0.2 = 0.28 px RMS; a good fit cannot do much better or worse.
    assert 0.25 < res.rms_px < 0.3
    assert res.rig[0].translation.tolist() == [0.0, 0.0, 0.0]  # world = left camera


def test_rendered_capture_end_to_end(aprilgrid, truth_rig, rendered_aprilgrid):
    """Images -> detector -> solver on 16 views: looser tolerances (1 %, 1 mm, 0.3 deg)."""
    _, images = rendered_aprilgrid
    det = BoardDetector(aprilgrid)
    views = [[det.detect(img, f"v{i}") for img in pair] for i, pair in enumerate(images)]
    res = calibrate_rig(aprilgrid, views, NAMES, SIZES, SolveOptions(min_views=8))
    focal, base, rot = _errors(res.rig, truth_rig)
    assert focal < 1.0 and base < 1.0 and rot < 0.3 and res.rms_px < 0.3
    assert len(res.views) == 16 and all(len(v.rms_px) == 2 for v in res.views)


def test_outlier_view_is_rejected_and_listed(aprilgrid, truth_rig):
    rng = np.random.default_rng(4)
    views = corner_views(
        aprilgrid,
        truth_rig,
        random_poses(aprilgrid, truth_rig, 20, rng, partial_fraction=0),
        0.2,
        rng,
    )
    bad = views[5][0]
    bad.image_points = bad.image_points + rng.normal(
        0, 4.0, bad.image_points.shape
    )  # e.g. a blurred frame
    res = calibrate_rig(aprilgrid, views, NAMES, SIZES, SolveOptions(min_views=8))
    rec = res.views[5]
    assert rec.used == [False, False] or rec.used == [False, True]
    assert "outlier in camera left intrinsics" in rec.reasons[0]
    assert sum(all(v.used) for v in res.views) == 19
    assert _errors(res.rig, truth_rig)[0] < 0.5


def test_too_few_views_is_input_error(aprilgrid, truth_rig):
    rng = np.random.default_rng(5)
    views = corner_views(
        aprilgrid,
        truth_rig,
        random_poses(aprilgrid, truth_rig, 4, rng, partial_fraction=0),
        0.2,
        rng,
    )
    with pytest.raises(
        InputError, match=r"camera left: only 4 good views of the board, need at least 10"
    ):
        calibrate_rig(aprilgrid, views, NAMES, SIZES, SolveOptions(min_views=10))


def test_numpy_projection_of_the_bundle_adjustment_matches_opencv():
    rng = np.random.default_rng(6)
    X = np.column_stack(
        [rng.uniform(-100, 100, 50), rng.uniform(-80, 80, 50), rng.uniform(300, 600, 50)]
    )
    K = np.array([[560.0, 0, 250.0], [0, 555.0, 190.0], [0, 0, 1]])
    for d in (
        np.array([-0.28, 0.11, 0.001, -0.0005, -0.02]),
        np.array(
            [-0.2, 0.05, 0.001, 0.002, 0.01, 0.02, -0.01, 0.003, 0.001, -0.002, 0.0005, 0.0001]
        ),
    ):
        want = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, d)[0].reshape(-1, 2)
        got = project_numpy(X, np.concatenate([[560.0, 555.0, 250.0, 190.0], d]))
        np.testing.assert_allclose(got, want, atol=1e-9)

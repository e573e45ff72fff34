"""Calibration on real photographs against OpenCV's standard recipes computed in the same test.

Chessboard images: OpenCV's stereo sample pairs (Debian package ``opencv-doc``, installed by
.ci/run; see tests/fixtures/README.md): 13 views per camera of a 9 x 6 inner-corner
chessboard, 640 x 480, squares 20-45 px across. The recipe is ``findChessboardCorners``,
``cornerSubPix`` with an 11 x 11 half-window, ``calibrateCamera``.

The recipe's fixed 11 px half-window is too large for squares this small: its RMS error is
twice that of the same recipe with a 5-7 px window, and its focal lengths sit off the
plateau that windows of 4-8 px agree on. ``test_fixed_11px_window_is_biased_on_rendered_views``
shows the same against ground truth, so intrinsics are compared with the recipe on that
plateau, not with the biased 11 px figure.

Dot-grid images: ViSP's four photographs of its 6 x 6 dot grid, from another camera (Debian
package ``visp-images-data``, installed by .ci/run; see tests/fixtures/README.md), 640 x 480,
dots 20 mm across and 30 mm apart (the printed grid2d.pdf), up to 35-60 px across in the
images (the digits printed between some dots are blobs too, which the grid finder skips). The
recipe is ``findCirclesGrid`` (symmetric grid) and ``calibrateCamera``.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from visemecap.calibration.boards import board_from_dict, load_board
from visemecap.calibration.detect import BoardDetector
from visemecap.calibration.recipe import (
    OPENCV_SAMPLES,
    VISP_CALIBRATION,
    circles_recipe,
    grid_points,
    standard_recipe,
)
from visemecap.calibration.solve import SolveOptions, calibrate_intrinsics
from visemecap.simulators.boards import BoardRenderer, RenderSettings, default_rig, random_poses

OPENCV_DATA = Path(OPENCV_SAMPLES)
VISP_DATA = Path(VISP_CALIBRATION)
SIZE = (640, 480)
PATTERN = (9, 6)
SQUARE_MM = 25.0


def _need(path: Path, package: str) -> None:
    if not path.is_dir():
        reason = f"{path} missing: install the Debian package {package} (.ci/run does)"
        if os.environ.get("CI"):
            pytest.fail(f"CI is set and {reason}")
        pytest.skip(reason)


@pytest.fixture(scope="module")
def board():
    return board_from_dict(
        {"type": "chessboard", "inner_corners": list(PATTERN), "square_mm": SQUARE_MM}
    )


def _grid_points() -> np.ndarray:
    return grid_points(PATTERN, SQUARE_MM)


def recipe(images: list[np.ndarray], half_window: int = 11):
    """OpenCV's standard recipe: (views found, RMS px, K (3, 3))."""
    r = standard_recipe(images, PATTERN, SQUARE_MM, half_window)
    return r.n_found, r.rms_px, r.K


def _intrinsics(K) -> np.ndarray:
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])


@pytest.mark.parametrize("camera", ["left", "right"])
def test_opencv_sample_pairs_match_or_beat_the_standard_recipe(camera, board):
    _need(OPENCV_DATA, "opencv-doc")
    files = sorted(OPENCV_DATA.glob(f"{camera}[0-9][0-9].jpg"))
    assert len(files) == 13
    images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
    n_recipe, rms_recipe, K_recipe = recipe(images)

    detector = BoardDetector(board)
    dets = [detector.detect(g, str(f)) for g, f in zip(images, files)]
    ours = calibrate_intrinsics(board, dets, SIZE, camera, SolveOptions(min_views=10))

    assert sum(d.ok for d in dets) == n_recipe == 13
    assert len(ours.used) == 13 and not ours.rejected
    # RMS no worse than the recipe's (within 5 %); here about half of it.
    assert ours.rms_px <= 1.05 * rms_recipe
    # The recipe's own plateau: the same recipe with 5 and 7 px half-windows agrees within
    # 0.2 % on the focal lengths, while its 11 px window sits off it.
    plateau = [_intrinsics(recipe(images, hw)[2]) for hw in (5, 7)]
    assert np.abs(plateau[0][:2] / plateau[1][:2] - 1).max() < 0.002
    reference = np.mean(plateau, axis=0)
    assert np.abs(_intrinsics(K_recipe)[:2] / reference[:2] - 1).min() > 0.003
    est = _intrinsics(ours.K)
    assert np.abs(est[:2] / reference[:2] - 1).max() < 0.005  # focal lengths within 0.5 %
    assert np.abs(est[2:] - reference[2:]).max() < 0.005 * SIZE[0]  # principal point, px
    # An independent detector without cornerSubPix (OpenCV's sector-based one) agrees with
    # us on the focal lengths better than with the 11 px recipe.
    sb = [
        c
        for ok, c in (
            cv2.findChessboardCornersSB(g, PATTERN, flags=cv2.CALIB_CB_ACCURACY) for g in images
        )
        if ok
    ]
    _, K_sb, *_ = cv2.calibrateCamera([_grid_points()] * len(sb), sb, SIZE, None, None)
    f_sb = _intrinsics(K_sb)[:2]
    assert (np.abs(est[:2] - f_sb) < np.abs(_intrinsics(K_recipe)[:2] - f_sb)).all()


def test_fixed_11px_window_is_biased_on_rendered_views(board):
    """Ground truth at the real images' pixel scale (640 x 480, squares 13-30 px): the 11 px
    recipe misses the true focal length and doubles the RMS; our window does neither."""
    rig = default_rig(size=SIZE)
    rng = np.random.default_rng(3)
    poses = random_poses(board, rig, 14, rng, distance_mm=(330.0, 560.0), partial_fraction=0.0)
    renderer = BoardRenderer(
        board, rig, RenderSettings(supersample=3, blur_sigma_px=0.8, texture_px_per_mm=8.0)
    )
    images = [renderer.render(p, 0, rng) for p in poses]
    truth = _intrinsics(rig.cameras[0].matrix)
    n, rms_recipe, K_recipe = recipe(images)
    dets = [BoardDetector(board).detect(g) for g in images]
    ours = calibrate_intrinsics(board, dets, SIZE, "left", SolveOptions(min_views=10))
    assert sum(d.ok for d in dets) >= n >= 12
    err_ours = np.abs(_intrinsics(ours.K)[:2] / truth[:2] - 1).max()
    err_recipe = np.abs(_intrinsics(K_recipe)[:2] / truth[:2] - 1).max()
    assert err_ours < 0.001  # focal lengths within 0.1 % of the truth
    assert err_recipe > 2 * err_ours and err_recipe > 0.002
    assert rms_recipe > 3 * ours.rms_px


def test_visp_dot_grid_photographs_match_the_standard_recipe():
    """Another camera, another board type. The dots are large and sharp, so OpenCV's own
    blob centres are what both use; what is compared is the rest of the path (the board
    definition, the detector's blob sizes and grid checks, the numbering, the solver): the
    same views found, RMS within 5 % and intrinsics within 0.5 % of the recipe's."""
    _need(VISP_DATA, "visp-images-data")
    files = sorted(VISP_DATA.glob("grid36-0[0-9].pgm"))
    assert len(files) == 4
    images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
    ref = circles_recipe(images, (6, 6), 30.0)
    board = load_board("circlegrid_6x6_30mm")
    detector = BoardDetector(board)
    dets = [detector.detect(g, str(f)) for g, f in zip(images, files)]
    ours = calibrate_intrinsics(board, dets, SIZE, "visp", SolveOptions(min_views=4))

    assert [d.n_corners for d in dets] == [36] * 4 and ref.n_found == 4
    assert len(ours.used) == 4 and not ours.rejected
    assert ours.rms_px <= 1.05 * ref.rms_px
    assert ours.rms_px < 0.5  # px: a real fit, not a degenerate one
    est, recipe_k = _intrinsics(ours.K), _intrinsics(ref.K)
    assert np.abs(est[:2] / recipe_k[:2] - 1).max() < 0.005  # focal lengths within 0.5 %
    assert np.abs(est[2:] - recipe_k[2:]).max() < 0.005 * SIZE[0]  # principal point, px
    # Every dot numbered upright in the image: rows run left to right, columns top to bottom.
    for d in dets:
        grid = d.image_points.reshape(6, 6, 2)
        assert (np.diff(grid[..., 0], axis=1) > 0).all() and (
            np.diff(grid[..., 1], axis=0) > 0
        ).all()

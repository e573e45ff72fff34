"""OpenCV's standard recipes, the references our calibration is compared with.

Chessboards: ``findChessboardCorners`` (default flags), ``cornerSubPix`` with an 11 x 11
half-window (30 iterations, 0.001 px), ``calibrateCamera`` (5 distortion coefficients), as
OpenCV's calibration samples and tutorials do it. Dot grids: ``findCirclesGrid`` with
``CALIB_CB_SYMMETRIC_GRID`` and its default blob detector, then ``calibrateCamera``. Used by
the real-image tests and ``benchmarks/calibration.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Real photographs the comparison runs on: OpenCV's stereo samples (Debian ``opencv-doc``).
OPENCV_SAMPLES = "/usr/share/doc/opencv-doc/examples/data"
#: ViSP's photographs of its 6 x 6 dot grid (Debian ``visp-images-data``): ``grid36-0N.pgm``.
VISP_CALIBRATION = "/usr/share/visp-images-data/ViSP-images/calibration"
CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)


@dataclass
class RecipeResult:
    """``n_found`` views with the board; ``rms_px`` as ``calibrateCamera`` returns it (the
    RMS of reprojection residuals, px); ``K`` (3, 3) and ``D`` (5,) the intrinsics."""

    n_found: int
    rms_px: float
    K: np.ndarray
    D: np.ndarray


def grid_points(pattern: tuple[int, int], square_mm: float) -> np.ndarray:
    """(cols * rows, 3) float32 board points of a ``pattern = (cols, rows)`` grid (inner
    corners of a chessboard, dot centres of a dot grid) with pitch ``square_mm``, row by row."""
    obj = np.zeros((pattern[0] * pattern[1], 3), np.float32)
    obj[:, :2] = np.mgrid[0 : pattern[0], 0 : pattern[1]].T.reshape(-1, 2) * square_mm
    return obj


def standard_recipe(
    images: list[np.ndarray], pattern: tuple[int, int], square_mm: float, half_window: int = 11
) -> RecipeResult:
    """Calibrate one camera from grey images ((h, w) uint8) with the standard recipe."""
    found = []
    for g in images:
        ok, c = cv2.findChessboardCorners(g, pattern)
        if ok:
            found.append(cv2.cornerSubPix(g, c, (half_window,) * 2, (-1, -1), CRITERIA))
    size = (images[0].shape[1], images[0].shape[0])
    obj = [grid_points(pattern, square_mm)] * len(found)
    rms, K, D, *_ = cv2.calibrateCamera(obj, found, size, None, None)
    return RecipeResult(len(found), float(rms), K, D.ravel())


def circles_recipe(
    images: list[np.ndarray], dots: tuple[int, int], spacing_mm: float
) -> RecipeResult:
    """Calibrate one camera from grey images ((h, w) uint8) of a symmetric ``dots = (cols,
    rows)`` dot grid with OpenCV's standard recipe."""
    found = []
    for g in images:
        ok, c = cv2.findCirclesGrid(g, dots, flags=cv2.CALIB_CB_SYMMETRIC_GRID)
        if ok:
            found.append(c)
    size = (images[0].shape[1], images[0].shape[0])
    obj = [grid_points(dots, spacing_mm)] * len(found)
    rms, K, D, *_ = cv2.calibrateCamera(obj, found, size, None, None)
    return RecipeResult(len(found), float(rms), K, D.ravel())

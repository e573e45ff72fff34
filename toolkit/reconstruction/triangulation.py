"""Two-view triangulation with per-point reprojection error (vectorised, OpenCV's linear
triangulation on undistorted normalised coordinates: ~1 M points/s per the field notes)."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calibration.model import StereoRig


@dataclass
class Triangulated:
    """``points`` (..., 3) mm world (NaN where rejected or unseen); ``reprojection_px``
    (...,) RMS over the two views of the reprojection residual, px (NaN where unseen);
    ``rejected`` (...,) bool, seen by both cameras but above the threshold."""

    points: np.ndarray
    reprojection_px: np.ndarray
    rejected: np.ndarray


def triangulate_pair(rig: StereoRig, px0: np.ndarray, px1: np.ndarray,
                     max_reprojection_px: float = 2.0) -> Triangulated:
    """Triangulate points seen by the rig's two cameras.

    Parameters
    ----------
    px0, px1 : (..., 2) distorted pixel coordinates in camera 0 and 1 (NaN = not seen), the same
        marker at the same instant in each (see :mod:`toolkit.reconstruction.temporal`).
    max_reprojection_px : points whose RMS reprojection error exceeds this are rejected.
    """
    if len(rig) != 2:
        raise ValueError(f"triangulate_pair needs a two-camera rig, got {len(rig)} cameras")
    shape = np.shape(px0)[:-1]
    a = np.asarray(px0, float).reshape(-1, 2)
    b = np.asarray(px1, float).reshape(-1, 2)
    ok = np.isfinite(a).all(1) & np.isfinite(b).all(1)
    pts = np.full((len(a), 3), np.nan)
    err = np.full(len(a), np.nan)
    if ok.any():
        c0, c1 = rig[0], rig[1]
        n0 = c0.undistort_points(a[ok])
        n1 = c1.undistort_points(b[ok])
        X = cv2.triangulatePoints(c0.extrinsic[:3], c1.extrinsic[:3], n0.T, n1.T)
        with np.errstate(divide="ignore", invalid="ignore"):
            P = (X[:3] / X[3]).T
        # Reprojection residuals in undistorted pixels: reproject into each camera's
        # normalised image plane and scale by its focal lengths (no second pass through the
        # distortion model, which would cost more than the triangulation itself).
        sq = np.zeros(len(P))
        for cam, obs in ((c0, n0), (c1, n1)):
            pc = cam.to_camera(P)
            with np.errstate(divide="ignore", invalid="ignore"):
                d = pc[:, :2] / pc[:, 2:3] - obs
            sq += (cam.matrix[0, 0] * d[:, 0]) ** 2 + (cam.matrix[1, 1] * d[:, 1]) ** 2
        pts[ok] = P
        err[ok] = np.sqrt(0.5 * sq)
    rejected = ok & ~(err <= max_reprojection_px)
    pts[rejected] = np.nan
    return Triangulated(pts.reshape(shape + (3,)), err.reshape(shape), rejected.reshape(shape))

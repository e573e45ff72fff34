"""Two-view triangulation with per-point reprojection error, vectorised: linear (DLT)
triangulation on undistorted normalised coordinates, solved in closed form per point from one
small matrix product over all points (``cv2.triangulatePoints`` decomposes a 4x4 system per
point). Undistortion is :func:`toolkit.reconstruction.undistortion.undistort_normalised`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from visemecap.calibration.model import StereoRig
from visemecap.toolkit.reconstruction.undistortion import undistort_normalised

_BLOCK = 16_384  # points per pass: ~20 float64 temporaries of this length fit in L2 cache


@dataclass
class Triangulated:
    """``points`` (..., 3) mm world (NaN where rejected or unseen); ``reprojection_px``
    (...,) RMS over the two views of the reprojection residual, px (NaN where unseen);
    ``rejected`` (...,) bool, seen by both cameras but above the threshold."""

    points: np.ndarray
    reprojection_px: np.ndarray
    rejected: np.ndarray


def triangulate_pair(
    rig: StereoRig, px0: np.ndarray, px1: np.ndarray, max_reprojection_px: float = 2.0
) -> Triangulated:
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
    # per column: isfinite(...).all(axis=1) is a slow reduction over a length-2 axis
    ok = np.isfinite(a[:, 0])
    for col in (a[:, 1], b[:, 0], b[:, 1]):
        ok &= np.isfinite(col)
    pts = np.full((len(a), 3), np.nan)
    err = np.full(len(a), np.nan)
    if ok.any():
        every = bool(ok.all())
        a_ok, b_ok = (a, b) if every else (a[ok], b[ok])
        P = np.empty((len(a_ok), 3))
        e = np.empty(len(a_ok))
        # blocks that stay in cache: every step is a handful of elementwise passes
        for s in range(0, len(a_ok), _BLOCK):
            block = slice(s, s + _BLOCK)
            P[block], e[block] = _triangulate_block(rig, a_ok[block], b_ok[block])
        if every:
            pts, err = P, e
        else:
            pts[ok], err[ok] = P, e
    rejected = ok & ~(err <= max_reprojection_px)
    pts[rejected] = np.nan
    return Triangulated(pts.reshape(shape + (3,)), err.reshape(shape), rejected.reshape(shape))


def _triangulate_block(rig: StereoRig, a: np.ndarray, b: np.ndarray):
    """(n, 2) finite distorted pixels of each camera -> (n, 3) mm points (a view of a
    (3, n) array) and (n,) RMS reprojection error, px."""
    c0, c1 = rig[0], rig[1]
    n0 = undistort_normalised(c0, a)  # (2, n)
    n1 = undistort_normalised(c1, b)
    e0, e1 = c0.extrinsic[:3], c1.extrinsic[:3]
    P = _linear_two_view(e0, e1, n0, n1)  # (3, n)
    # Reprojection residuals in undistorted pixels: reproject into each camera's normalised
    # image plane and scale by its focal lengths (no second pass through the distortion
    # model, which would cost more than the triangulation itself).
    # A fisheye lens compresses the periphery far below the focal length's scale, so its
    # residuals are taken in distorted pixels through the lens model instead.
    sq = np.zeros(P.shape[1])
    for cam, e, obs, px in ((c0, e0, n0, a), (c1, e1, n1, b)):
        if cam.fisheye:
            d = cam.project(P.T) - px
            sq += np.sum(d * d, axis=1)
            continue
        pc = np.einsum("ij,jn->in", e[:, :3], P)  # einsum: see _linear_two_view
        pc += e[:, 3:]
        with np.errstate(divide="ignore", invalid="ignore"):
            for k in (0, 1):
                d = pc[k] / pc[2]
                d -= obs[k]
                d *= cam.matrix[k, k]
                d *= d
                sq += d
    sq *= 0.5
    np.sqrt(sq, out=sq)
    return P.T, sq


def _linear_two_view(p0: np.ndarray, p1: np.ndarray, n0: np.ndarray, n1: np.ndarray) -> np.ndarray:
    """Inhomogeneous DLT for two views, in closed form.

    ``p0``, ``p1``: (3, 4) ``[R | t]`` of each camera; ``n0``, ``n1``: (2, n) normalised image
    coordinates. Each view gives two equations ``(x p[2] - p[0]) . (X, 1) = 0`` and
    ``(y p[2] - p[1]) . (X, 1) = 0``; the four are solved in least squares through their 3x3
    normal equations by Cramer's rule, elementwise over all points. Every entry of the normal
    equations is linear in ``(x^2 + y^2, x, y, 1)`` of each view, so all nine distinct entries
    come from one (9, 7) @ (7, n) matrix product. Returns (3, n) mm (NaN where the rays are
    parallel). Same solution as ``cv2.triangulatePoints`` to ~1e-12 mm.
    """
    n = n0.shape[1]
    feats = np.empty((7, n))
    for v, q in enumerate((n0, n1)):
        np.multiply(q[0], q[0], out=feats[3 * v])
        feats[3 * v] += q[1] * q[1]
        feats[3 * v + 1 : 3 * v + 3] = q
    feats[6] = 1.0
    # einsum's own loop, not BLAS: a threaded GEMM this skinny is ~20x slower on a busy machine
    m = np.einsum("ij,jn->in", _normal_equation_coefficients(p0, p1), feats)
    a, b, c, d, e, f, v0, v1, v2 = m
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d  # cofactors (symmetric)
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00
    det += b * c01
    det += c * c02
    out = np.empty((3, n))
    with np.errstate(divide="ignore", invalid="ignore"):
        for row, (k0, k1, k2) in enumerate(((c00, c01, c02), (c01, c11, c12), (c02, c12, c22))):
            r = out[row]
            np.multiply(k0, v0, out=r)
            r += k1 * v1
            r += k2 * v2
            r /= det
    out[:, ~np.isfinite(out.sum(axis=0))] = np.nan
    return out


_ENTRIES = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2), (0, 3), (1, 3), (2, 3))


def _normal_equation_coefficients(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """(9, 7): the normal-equation entries ``M00 M01 M02 M11 M12 M22 v0 v1 v2`` as linear
    functions of ``(q0, x0, y0, q1, x1, y1, 1)``, ``q = x^2 + y^2`` of each view. For rows
    ``r = x p[2] - p[0]`` and ``s = y p[2] - p[1]``: ``r_i r_j + s_i s_j = q p2i p2j
    - x (p2i p0j + p0i p2j) - y (p2i p1j + p1i p2j) + p0i p0j + p1i p1j``; ``v_i`` is
    ``-(M_i3)``."""
    coef = np.zeros((9, 7))
    for row, (i, j) in enumerate(_ENTRIES):
        sign = -1.0 if j == 3 else 1.0
        for v, p in enumerate((p0, p1)):
            coef[row, 3 * v] += sign * p[2, i] * p[2, j]
            coef[row, 3 * v + 1] -= sign * (p[2, i] * p[0, j] + p[0, i] * p[2, j])
            coef[row, 3 * v + 2] -= sign * (p[2, i] * p[1, j] + p[1, i] * p[2, j])
            coef[row, 6] += sign * (p[0, i] * p[0, j] + p[1, i] * p[1, j])
    return coef

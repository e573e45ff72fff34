"""Fast undistortion to normalised image coordinates for the five-coefficient Brown-Conrady
model (k1, k2, p1, p2, k3), by Newton's method on all points at once.

``cv2.undistortPoints`` with a tight stopping rule (1e-12 px) runs a linearly converging
fixed-point iteration per point and costs more than the whole triangulation; Newton's method
with the model's analytic 2x2 Jacobian converges quadratically, so three or four vectorised
steps reach machine precision. Cameras outside this model (rational, thin-prism or tilted
coefficients, fisheye lenses, a skewed camera matrix) and the rare points where Newton does
not settle go through ``PinholeCamera.undistort_points`` (OpenCV) instead, so every result is
OpenCV's to its own precision."""

from __future__ import annotations

import numpy as np

from visemecap.calibration.model import PinholeCamera

_MAX_STEPS = 12
_RESIDUAL_TOL_PX = 1e-10  # stop when every point reprojects this close; else OpenCV


def undistort_normalised(camera: PinholeCamera, px: np.ndarray) -> np.ndarray:
    """Distorted pixels -> normalised image coordinates ``(x/z, y/z)``.

    Parameters
    ----------
    camera : the camera whose ``matrix`` and ``distortions`` apply.
    px : (n, 2) float64 distorted pixel coordinates, all finite.

    Returns
    -------
    (2, n) float64: row 0 the x, row 1 the y normalised coordinates (rows, so that callers
    work on contiguous coordinate arrays).
    """
    K = camera.matrix
    d = np.zeros(5)
    coeffs = np.ravel(np.asarray(camera.distortions, dtype=np.float64))
    d[: min(5, len(coeffs))] = coeffs[:5]
    if camera.fisheye or np.any(coeffs[5:]) or K[0, 1] != 0.0:
        return np.ascontiguousarray(camera.undistort_points(px).T)
    k1, k2, p1, p2, k3 = d
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    xd = (px[:, 0] - cx) / fx
    yd = (px[:, 1] - cy) / fy
    out = np.empty((2, len(px)))
    x, y = out[0], out[1]
    x[:] = xd
    y[:] = yd
    for _ in range(_MAX_STEPS):
        ex, ey, parts = _residual(x, y, xd, yd, k1, k2, p1, p2, k3)
        worst = max(np.abs(ex).max(initial=0.0) * fx, np.abs(ey).max(initial=0.0) * fy)
        if worst <= _RESIDUAL_TOL_PX:  # NaN never passes: the fallback below takes it
            return out
        j11, j12, j22 = _jacobian(x, y, k1, k2, p1, p2, k3, *parts)
        det = j11 * j22
        det -= j12 * j12
        dx = j22 * ex
        dx -= j12 * ey
        dx /= det
        dy = j11 * ey
        dy -= j12 * ex
        dy /= det
        x -= dx
        y -= dy
    ex, ey, _ = _residual(x, y, xd, yd, k1, k2, p1, p2, k3)
    bad = ~((np.abs(ex) * fx <= _RESIDUAL_TOL_PX) & (np.abs(ey) * fy <= _RESIDUAL_TOL_PX))
    out[:, bad] = camera.undistort_points(px[bad]).T
    return out


def _residual(x, y, xd, yd, k1, k2, p1, p2, k3):
    """Residual ``(ex, ey)`` of the distortion model at ``(x, y)`` against ``(xd, yd)``, all
    (n,), and the intermediates ``(xx, yy, xy, r2, g)`` the Jacobian reuses."""
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    g = k3 * r2  # radial factor 1 + k1 r2 + k2 r4 + k3 r6, by Horner
    g += k2
    g *= r2
    g += k1
    g *= r2
    g += 1.0
    ex = x * g
    ex += (2.0 * p1) * xy
    ex += p2 * (r2 + 2.0 * xx)
    ex -= xd
    ey = y * g
    ey += p1 * (r2 + 2.0 * yy)
    ey += (2.0 * p2) * xy
    ey -= yd
    return ex, ey, (xx, yy, xy, r2, g)


def _jacobian(x, y, k1, k2, p1, p2, k3, xx, yy, xy, r2, g):
    """Jacobian ``[[j11, j12], [j12, j22]]`` of the distortion model (symmetric for it)."""
    h = (3.0 * k3) * r2  # d g / d r2 = k1 + 2 k2 r2 + 3 k3 r4
    h += 2.0 * k2
    h *= r2
    h += k1
    h *= 2.0
    j11 = h * xx
    j11 += g
    j11 += (2.0 * p1) * y
    j11 += (6.0 * p2) * x
    j12 = h * xy
    j12 += (2.0 * p1) * x
    j12 += (2.0 * p2) * y
    j22 = h * yy
    j22 += g
    j22 += (6.0 * p1) * y
    j22 += (2.0 * p2) * x
    return j11, j12, j22

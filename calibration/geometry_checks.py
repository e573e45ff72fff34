"""Is a calibration a usable camera rig? Checks every calibration read or solved.

A camera-model file can hold finite numbers of the right shapes and still describe no camera:
a singular intrinsic matrix, a distortion that no lens has, two cameras in one place. Such a
rig would triangulate nonsense without complaint, so it is refused, naming the camera, the key
and what is wrong:

* **matrix**: the shape ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``; ``fx, fy > 0`` (else it is
  singular or mirrors the image); focal lengths between :data:`FOCAL_RANGE` image widths
  (fields of view from about 0.6 to 170 degrees); ``fx / fy`` within :data:`MAX_ASPECT`;
  skew below ``fx``; the principal point within half an image of the image.
* **distortions**: every coefficient within ``±MAX_DISTORTION``. Pinhole model: over a grid
  of pixels covering the whole image, undistortion must have an answer that projects back to
  the pixel within :data:`ROUND_TRIP_PX` (a distortion that folds the image back on itself
  does not), and the distortion may shrink or stretch the field by at most
  :data:`MAX_FIELD_SCALE` at any of those pixels. Fisheye model: the image angle must rise
  steadily with the angle from the axis until it reaches the farthest pixel, within 180
  degrees.
* **translation**: every two cameras at least :data:`MIN_BASELINE_MM` apart (their optical
  centres), since depth comes from the baseline.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from visemecap.calibration.model import PinholeCamera, StereoRig

#: Smallest distance between two cameras' optical centres, mm.
MIN_BASELINE_MM = 1.0
#: Largest magnitude of any distortion coefficient (real lenses, even with the rational model,
#: stay orders of magnitude below).
MAX_DISTORTION = 1e4
#: Focal lengths from/to these multiples of the image's larger side.
FOCAL_RANGE = (0.05, 100.0)
#: Largest fx / fy (or fy / fx).
MAX_ASPECT = 5.0
#: Largest error of pixel -> undistort -> project, px.
ROUND_TRIP_PX = 1.0
#: Largest factor by which the pinhole distortion scales a pixel's distance from the centre.
MAX_FIELD_SCALE = 5.0
#: What each checked key must be (the "expected" part of the message).
EXPECTED = {
    "matrix": "[[fx, s, cx], [0, fy, cy], [0, 0, 1]] of a real camera (fx, fy > 0 px)",
    "distortions": "the distortion coefficients of a real lens",
    "translation": f"camera centres at least {MIN_BASELINE_MM:g} mm apart",
}


def camera_problem(cam: PinholeCamera) -> tuple[str, str] | None:
    """The first reason ``cam`` is not a usable camera, as ``(key, problem)``, or None."""
    w, h = cam.size
    K = cam.matrix
    if not np.isfinite(K).all():
        return "matrix", "not all finite"
    scale = max(abs(K[0, 0]), abs(K[1, 1]), 1.0)
    if max(abs(K[1, 0]), abs(K[2, 0]), abs(K[2, 1])) > 1e-9 * scale or abs(K[2, 2] - 1) > 1e-9:
        return "matrix", (
            f"not a camera matrix (rows {np.round(K, 6).tolist()}): the bottom row must be "
            "[0, 0, 1] and the element below fx zero"
        )
    fx, fy, skew = K[0, 0], K[1, 1], K[0, 1]
    if fx <= 0 or fy <= 0:
        return "matrix", (
            f"singular or mirrored: focal lengths fx = {fx:g} px, fy = {fy:g} px must both be "
            "positive"
        )
    lo, hi = (r * max(w, h) for r in FOCAL_RANGE)
    for name, f in (("fx", fx), ("fy", fy)):
        if not lo <= f <= hi:
            fov = math.degrees(2 * math.atan(max(w, h) / (2 * f)))
            return "matrix", (
                f"{name} = {f:g} px is no lens for a {w}x{h} image (a {fov:.3g} degree field "
                f"of view; focal lengths between {lo:g} and {hi:g} px are accepted)"
            )
    if max(fx / fy, fy / fx) > MAX_ASPECT:
        return "matrix", f"fx / fy = {fx / fy:.3g}: pixels {MAX_ASPECT:g} times taller than wide"
    if abs(skew) >= fx:
        return "matrix", f"skew s = {skew:g} px is not below fx = {fx:g} px"
    cx, cy = K[0, 2], K[1, 2]
    if not (-0.5 * w <= cx <= 1.5 * w and -0.5 * h <= cy <= 1.5 * h):
        return "matrix", (
            f"principal point ({cx:g}, {cy:g}) px lies more than half an image outside the "
            f"{w}x{h} image"
        )
    return _distortion_problem(cam)


def _distortion_problem(cam: PinholeCamera) -> tuple[str, str] | None:
    from visemecap.calibration.model import DISTORTION_NAMES

    d = cam.distortions
    names = ("k1", "k2", "k3", "k4") if cam.fisheye else DISTORTION_NAMES
    for name, v in zip(names, d):
        if not math.isfinite(v) or abs(v) > MAX_DISTORTION:
            return "distortions", (
                f"{name} = {v:g} is no lens distortion (coefficients beyond "
                f"±{MAX_DISTORTION:g} are not physical)"
            )
    w, h = cam.size
    u, v = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 7))
    px = np.column_stack([u.ravel(), v.ravel()])
    if cam.fisheye:
        return _fisheye_problem(cam, px)
    xy = cam.undistort_points(px)
    centred = replace(cam, rotation=np.zeros(3), translation=np.zeros(3), extra={})
    with np.errstate(invalid="ignore", over="ignore"):
        back = centred.project(np.column_stack([xy, np.ones(len(xy))]))
        err = np.linalg.norm(back - px, axis=1)
    bad = ~(err <= ROUND_TRIP_PX)
    if bad.any():
        i = int(np.flatnonzero(bad)[np.argmax(np.nan_to_num(err[bad], nan=np.inf))])
        return "distortions", (
            f"the distortion folds the image: pixel ({px[i, 0]:.0f}, {px[i, 1]:.0f}) has no "
            f"undistorted direction that projects back onto it (off by {err[i]:.3g} px), which "
            "no lens does within its own image; recalibrate with views that reach the image "
            "corners, or with a simpler --distortion model"
        )
    K = cam.matrix
    distorted = np.column_stack([px, np.ones(len(px))]) @ np.linalg.inv(K).T
    r_d, r = np.linalg.norm(distorted[:, :2], axis=1), np.linalg.norm(xy, axis=1)
    far = r_d > 0.05 * max(w, h) / K[0, 0]  # the ratio says nothing near the centre
    ratio = r_d[far] / np.maximum(r[far], 1e-300)
    if far.any() and not (1 / MAX_FIELD_SCALE <= ratio.min() and ratio.max() <= MAX_FIELD_SCALE):
        k = int(np.argmax(np.abs(np.log(ratio))))
        return "distortions", (
            f"the distortion scales distances from the image centre by {ratio[k]:.3g} at pixel "
            f"({px[far][k, 0]:.0f}, {px[far][k, 1]:.0f}); a real lens stays within "
            f"{1 / MAX_FIELD_SCALE:g} to {MAX_FIELD_SCALE:g}"
        )
    return None


def _fisheye_problem(cam: PinholeCamera, px: np.ndarray) -> tuple[str, str] | None:
    """A fisheye lens may see beyond 90 degrees from its axis, where a pinhole direction (and
    so the round trip) does not exist; instead, the image angle ``theta_d(theta)`` must rise
    steadily from the axis until it covers the farthest pixel, within a half-angle of 180
    degrees."""
    k1, k2, k3, k4 = cam.distortions
    theta = np.linspace(0.0, np.pi, 4001)
    t2 = theta * theta
    theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    xy = (np.column_stack([px, np.ones(len(px))]) @ np.linalg.inv(cam.matrix).T)[:, :2]
    need = float(np.linalg.norm(xy, axis=1).max())  # the farthest pixel's image angle
    falls = np.flatnonzero(np.diff(theta_d) <= 0)
    end = falls[0] if falls.size else theta.size - 1
    if theta_d[: end + 1].max() < need:
        return "distortions", (
            f"the fisheye distortion folds the image: the image angle it gives stops rising at "
            f"{np.degrees(theta_d[end]):.3g} degrees, short of the {np.degrees(need):.3g} "
            "degrees the image corners need (within a 180 degree half-angle), which no lens "
            "does within its own image; recalibrate with views that reach the image corners"
        )
    return None


def rig_problems(rig: StereoRig) -> list[tuple[int, str, str]]:
    """Every camera's first problem and every pair of cameras too close together, as
    ``(camera index, key, problem)``; empty when the rig is usable."""
    out = []
    for i, cam in enumerate(rig.cameras):
        p = camera_problem(cam)
        if p is not None:
            out.append((i, *p))
    centres = [c.center_mm for c in rig.cameras]
    for j in range(1, len(centres)):
        for i in range(j):
            d = float(np.linalg.norm(centres[j] - centres[i]))
            if not d >= MIN_BASELINE_MM:
                a, b = rig.cameras[i].name, rig.cameras[j].name
                out.append(
                    (
                        j,
                        "translation",
                        f"the optical centres of cameras {a} and {b} are {d:.3g} mm apart: "
                        f"this baseline must be at least {MIN_BASELINE_MM:g} mm for depth to be "
                        "triangulated; were the same camera's images given for both, or is "
                        "the file in units other than mm?",
                    )
                )
    return out

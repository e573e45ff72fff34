"""Simulated calibration-board views through a known stereo rig, so tests know the truth.

Two levels:

* :func:`corner_views` — the exact projections of the board's corners with Gaussian pixel
  noise, dropping corners outside the image (tests the solver alone);
* :class:`BoardRenderer` — grey images: every pixel is integrated over ``supersample²``
  sub-pixel rays through the true lens model (distortion included) onto the printed board
  texture, then optical blur and sensor noise are added (tests detection and solving
  together).

Poses put the board 280–650 mm in front of the rig, tilted up to ``max_tilt_deg``, turned
in-plane at random, anywhere in the image, and for a fraction of the views partly outside
the image (partial views).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from visemecap.calibration.boards import Board, Chessboard
from visemecap.calibration.detect import MIN_CORNERS, ViewDetection, check_view
from visemecap.calibration.model import PinholeCamera, StereoRig
from visemecap.calibration.render import rasterize


def default_rig(
    baseline_mm: float = 120.0, size: tuple[int, int] = (512, 384), toe_in_deg: float = 4.0
) -> StereoRig:
    """The reference simulated stereo rig: two 512×384 cameras, ~50° horizontal field of view,
    moderate barrel distortion, the right camera ``baseline_mm`` to the right of the left one
    and turned ``toe_in_deg`` towards it. The world frame is the left camera's."""
    w, h = size
    s = w / 512.0
    left = PinholeCamera(
        "left",
        size,
        [[560.0 * s, 0, (w - 1) / 2 + 3.2 * s], [0, 558.5 * s, (h - 1) / 2 - 2.1 * s], [0, 0, 1]],
        [-0.28, 0.11, 0.0007, -0.0004, -0.02],
    )
    R = cv2.Rodrigues(np.array([0.6, -toe_in_deg, 0.8]) * np.pi / 180)[0]
    centre = np.array([baseline_mm, 1.5, -2.0])
    right = PinholeCamera(
        "right",
        size,
        [[566.0 * s, 0, (w - 1) / 2 - 4.4 * s], [0, 565.0 * s, (h - 1) / 2 + 1.7 * s], [0, 0, 1]],
        [-0.26, 0.09, -0.0005, 0.0006, -0.01],
        cv2.Rodrigues(R)[0].ravel(),
        -R @ centre,
    )
    return StereoRig([left, right], {"simulated": True})


def random_poses(
    board: Board,
    rig: StereoRig,
    n_views: int,
    rng: np.random.Generator,
    distance_mm: tuple[float, float] = (280.0, 650.0),
    max_tilt_deg: float = 45.0,
    partial_fraction: float = 0.25,
) -> np.ndarray:
    """Board poses (n_views, 4, 4), board frame -> world (left camera) frame, mm.

    Follows the usual capture advice: the board's centre goes on the ray through a random
    pixel of the left camera at a random distance, facing the rig, tilted up to
    ``max_tilt_deg`` about both image axes and turned in-plane at random. A pose is kept only
    if every corner is in both images (by 5 px), except for ``partial_fraction`` of the views,
    which are kept only if 30-80 % of the corners are in the left image (partial views)."""
    cam = rig.cameras[0]
    w, h = cam.size
    centre = board.points.mean(axis=0)
    # Base orientation: board faces the camera (its printed side's normal towards the camera).
    base = np.eye(3) if board.front_z < 0 else np.diag([1.0, -1.0, -1.0])
    poses = np.zeros((n_views, 4, 4))
    for i in range(n_views):
        partial = rng.random() < partial_fraction
        for _ in range(2000):
            u, v = rng.uniform(-0.1, 1.1) * w, rng.uniform(-0.1, 1.1) * h
            ray = np.append(cam.undistort_points(np.array([[u, v]]))[0], 1.0)
            target = ray / np.linalg.norm(ray) * rng.uniform(*distance_mm)
            ax, ay = np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg, 2))
            az = rng.uniform(-np.pi, np.pi)
            R = (
                cv2.Rodrigues(np.array([ax, 0, 0]))[0]
                @ cv2.Rodrigues(np.array([0, ay, 0]))[0]
                @ cv2.Rodrigues(np.array([0, 0, az]))[0]
                @ base
            )
            pose = np.eye(4)
            pose[:3, :3] = R
            pose[:3, 3] = target - R @ centre
            seen = [true_corners(board, c, pose, 5.0)[0].size / board.n_points for c in rig.cameras]
            if (0.3 <= seen[0] <= 0.8) if partial else min(seen) == 1.0:
                break
        else:  # pragma: no cover - only with a board far too big for the cameras
            raise ValueError(f"could not place board {board.name} in view of the rig")
        poses[i] = pose
    return poses


def true_corners(board: Board, camera: PinholeCamera, pose: np.ndarray, margin_px: float = 1.0):
    """Ideal corner projections in one camera: (ids (k,), px (k, 2)) of the corners that are in
    the image (by ``margin_px``) on the side of the board facing the camera."""
    world = board.points @ pose[:3, :3].T + pose[:3, 3]
    px = camera.project(world)
    # Printed side must face the camera: normal . (camera centre - corner) > 0.
    normal = pose[:3, :3] @ np.array([0.0, 0.0, float(board.front_z)])
    facing = (camera.center_mm - world) @ normal > 0
    keep = camera.in_image(px, margin_px) & facing
    return np.flatnonzero(keep), px[keep]


def corner_views(
    board: Board,
    rig: StereoRig,
    poses: np.ndarray,
    noise_px: float,
    rng: np.random.Generator,
    min_corners: int = MIN_CORNERS,
) -> list[list[ViewDetection]]:
    """Corner-level views: for each pose, one :class:`ViewDetection` per camera with the true
    projections plus N(0, noise_px²) noise on each coordinate, marked unusable by the same
    rule as detected views (too few corners, collinear)."""
    out = []
    for i, pose in enumerate(poses):
        per_cam = []
        for cam in rig.cameras:
            ids, px = true_corners(board, cam, pose)
            px = px + rng.normal(0.0, noise_px, px.shape)
            reason = "" if ids.size else "board not in view"
            if isinstance(board, Chessboard) and 0 < ids.size < board.n_points:
                reason = "chessboard not fully in view (its detector needs every inner corner)"
            det = ViewDetection(ids.astype(np.int64), px, cam.size, f"sim:{cam.name}#{i}", reason)
            per_cam.append(check_view(det, board, min_corners))
        out.append(per_cam)
    return out


@dataclass
class RenderSettings:
    """Image formation: ``supersample`` rays per pixel side; Gaussian optical blur
    ``blur_sigma_px``; sensor noise ``noise_dn`` (grey levels, σ); black ink and white paper
    levels; background level."""

    supersample: int = 3
    blur_sigma_px: float = 0.7
    noise_dn: float = 2.0
    black_dn: float = 25.0
    white_dn: float = 220.0
    background_dn: float = 110.0
    texture_px_per_mm: float = 8.0


class BoardRenderer:
    """Render grey images of a board through the true cameras of a rig."""

    def __init__(self, board: Board, rig: StereoRig, settings: RenderSettings | None = None):
        self.board, self.rig = board, rig
        self.settings = settings or RenderSettings()
        s = self.settings
        self.texture, self.margin_mm = rasterize(board, s.texture_px_per_mm)
        self._rays = [self._camera_rays(cam) for cam in rig.cameras]

    def _camera_rays(self, cam: PinholeCamera) -> np.ndarray:
        """(h*s, w*s, 3) normalised rays (x, y, 1) of every sub-pixel sample in camera frame.

        Rays are found by undistortion on a grid one pixel apart (plus a border) and
        interpolated bilinearly to the sub-pixel samples: the map is smooth, so this costs
        ~1e-4 px and saves undistorting s² times more points."""
        s = self.settings.supersample
        w, h = cam.size
        gu, gv = np.meshgrid(
            np.arange(-1, w + 1, dtype=np.float64), np.arange(-1, h + 1, dtype=np.float64)
        )
        xy = cam.undistort_points(np.stack([gu, gv], axis=-1).reshape(-1, 2)).reshape(
            h + 2, w + 2, 2
        )
        offs = (np.arange(s) + 0.5) / s - 0.5
        u = (np.arange(w)[:, None] + offs[None, :]).ravel() + 1.0  # grid index (border of 1)
        v = (np.arange(h)[:, None] + offs[None, :]).ravel() + 1.0
        iu, iv = np.floor(u).astype(int), np.floor(v).astype(int)
        au, av = (u - iu)[None, :, None], (v - iv)[:, None, None]
        # Exact bilinear interpolation (separable: the samples form a regular grid).
        top = xy[iv][:, iu] * (1 - au) + xy[iv][:, iu + 1] * au
        bottom = xy[iv + 1][:, iu] * (1 - au) + xy[iv + 1][:, iu + 1] * au
        out = top * (1 - av) + bottom * av
        return np.concatenate([out, np.ones(out.shape[:2] + (1,))], axis=-1)

    def render(
        self, pose: np.ndarray, camera: int, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """(h, w) uint8 image of the board at ``pose`` (board -> world, (4, 4)) in ``camera``."""
        s = self.settings
        cam = self.rig.cameras[camera]
        M = cam.extrinsic @ pose  # board -> camera
        Rt = M[:3, :3].T
        c_b = -Rt @ M[:3, 3]  # camera centre in the board frame
        d_b = self._rays[camera] @ Rt.T  # ray directions in the board frame
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = -c_b[2] / d_b[..., 2]
        xy = c_b[:2] + lam[..., None] * d_b[..., :2]
        front = (c_b[2] * self.board.front_z) > 0  # camera on the printed side
        valid = (lam > 0) & front
        pat = self.board.to_pattern(xy)
        k = s.texture_px_per_mm
        map_x = np.where(valid, (pat[..., 0] + self.margin_mm) * k - 0.5, -10).astype(np.float32)
        map_y = np.where(valid, (pat[..., 1] + self.margin_mm) * k - 0.5, -10).astype(np.float32)
        refl = cv2.remap(
            self.texture,
            map_x,
            map_y,
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=-1.0,
        )
        img = np.where(refl < 0, s.background_dn, s.black_dn + (s.white_dn - s.black_dn) * refl)
        w, h = cam.size
        img = img.reshape(h, s.supersample, w, s.supersample).mean(axis=(1, 3))
        if s.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), s.blur_sigma_px)
        if s.noise_dn > 0:
            rng = rng or np.random.default_rng()
            img = img + rng.normal(0.0, s.noise_dn, img.shape)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    def render_pairs(
        self, poses: np.ndarray, rng: np.random.Generator | None = None
    ) -> list[list[np.ndarray]]:
        """One image per camera for each pose: list (n_views) of lists (n_cameras)."""
        return [[self.render(p, k, rng) for k in range(len(self.rig.cameras))] for p in poses]

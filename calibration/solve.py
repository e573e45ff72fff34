"""Solving a stereo calibration from per-view detections.

The stable path: each camera's intrinsics alone with ``cv2.calibrateCamera``
(``cv2.fisheye.calibrate`` for fisheye lenses), then the pair's extrinsics with
``cv2.stereoCalibrate`` (``cv2.fisheye.stereoCalibrate``) and ``CALIB_FIX_INTRINSIC``, then,
optionally, a joint bundle adjustment of everything with ``scipy.optimize.least_squares``.
At each solve, views whose RMS reprojection error is an outlier (above ``outlier_factor`` ×
the median view and above ``min_outlier_px``) are rejected and listed with the reason.

Every error figure here is the **RMS of reprojection residuals in pixels**: the square root
of the mean over corners of the squared Euclidean distance between the detected corner and
the projection of its board point.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix, csc_matrix

from visemecap.calibration.boards import Board
from visemecap.calibration.detect import MIN_CORNERS, ViewDetection, _collinear
from visemecap.calibration.geometry_checks import rig_problems
from visemecap.calibration.model import PinholeCamera, StereoRig
from visemecap.errors import InputError

#: Distortion models: name -> (OpenCV flags, number of coefficients).
MODELS = {
    "standard": (0, 5),
    "rational": (cv2.CALIB_RATIONAL_MODEL, 8),
    "thin-prism": (cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_THIN_PRISM_MODEL, 12),
    "tilted": (cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_THIN_PRISM_MODEL | cv2.CALIB_TILTED_MODEL, 14),
}
#: Camera models: the pinhole model with one of :data:`MODELS`, or OpenCV's fisheye model.
CAMERA_MODELS = ("pinhole", "fisheye")
_BASE_FLAGS = getattr(cv2, "CALIB_FIX_SKEW", 0)  # square pixels: skew is not estimated
_FISHEYE_FLAGS = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


@dataclass
class SolveOptions:
    """Knobs of the solver.

    min_views : int
        Good views each camera needs; the pair needs ``max(3, min_views // 2)`` views seen by
        both cameras.
    camera_model : str
        ``"pinhole"`` or ``"fisheye"`` (:data:`CAMERA_MODELS`).
    distortion : str
        Pinhole distortion model, a key of :data:`MODELS` (ignored for fisheye).
    refine : bool
        Run the joint bundle adjustment after the stereo solve.
    outlier_factor, min_outlier_px : float
        A view is an outlier when its RMS exceeds both ``outlier_factor`` × the median view
        RMS and ``min_outlier_px``.
    min_corners : int
        Corners a view must share between the cameras to enter the stereo solve.
    """

    min_views: int = 10
    camera_model: str = "pinhole"
    distortion: str = "standard"
    refine: bool = False
    outlier_factor: float = 3.0
    min_outlier_px: float = 0.5
    min_corners: int = MIN_CORNERS


@dataclass
class ViewRecord:
    """What happened to one view (one image per camera)."""

    index: int
    sources: list[str]
    corners: list[int]
    common: int = 0
    used: list[bool] = field(default_factory=list)  # per camera, in the final model
    stereo: bool = False  # entered the stereo / joint solve
    reasons: list[str] = field(default_factory=list)  # per camera, why not used ("" if used)
    rms_px: list[float | None] = field(default_factory=list)  # per camera, final model

    def as_dict(self) -> dict:
        return {
            "index": self.index,
            "source": self.sources,
            "corners": self.corners,
            "common": self.common,
            "used": self.used,
            "stereo": self.stereo,
            "reason": self.reasons,
            "rms_px": [(-1.0 if r is None else round(float(r), 4)) for r in self.rms_px],
        }


@dataclass
class CalibrationResult:
    """A solved rig and its account.

    ``rig`` (world = first camera, mm); ``rms_px`` over every corner of every used view in
    the final model; ``stereo_rms_px`` from the stereo solve; ``intrinsic_rms_px`` per camera;
    ``views`` one record per view; ``method`` the steps run; ``coverage`` per camera the
    pixel positions of every corner used (n, 2)."""

    rig: StereoRig
    rms_px: float
    stereo_rms_px: float
    intrinsic_rms_px: list[float]
    views: list[ViewRecord]
    method: str
    coverage: list[np.ndarray]
    refined_rms_px: float | None = None


@dataclass
class _Intrinsics:
    K: np.ndarray
    D: np.ndarray
    rms_px: float
    poses: dict[int, tuple[np.ndarray, np.ndarray]]  # view -> (rvec, tvec) board -> camera
    used: list[int]
    rejected: dict[int, str]


def rms(residuals: np.ndarray) -> float:
    """RMS of (n, 2) pixel residuals (Euclidean per corner)."""
    r = np.asarray(residuals).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1)))) if r.size else float("nan")


def _reject(
    errors: dict[int, float], opts: SolveOptions, keep_at_least: int, what: str
) -> dict[int, str]:
    """Outlier views among ``errors`` (view -> RMS px), worst first, never leaving fewer than
    ``keep_at_least``."""
    if len(errors) <= keep_at_least:
        return {}
    med = float(np.median(list(errors.values())))
    thr = max(opts.outlier_factor * med, opts.min_outlier_px)
    worst = sorted((v for v, e in errors.items() if e > thr), key=lambda v: -errors[v])
    worst = worst[: max(0, len(errors) - keep_at_least)]
    return {
        v: f"outlier in {what}: view RMS {errors[v]:.2f} px > {thr:.2f} px "
        f"({opts.outlier_factor:g} x median {med:.2f} px)"
        for v in worst
    }


def calibrate_intrinsics(
    board: Board,
    detections: list[ViewDetection | None],
    size: tuple[int, int],
    name: str,
    opts: SolveOptions,
) -> _Intrinsics:
    """One camera's intrinsics from its usable views, rejecting outlier views.

    Raises InputError when fewer than ``opts.min_views`` usable views remain."""
    fisheye = opts.camera_model == "fisheye"
    flags = _BASE_FLAGS | MODELS[opts.distortion][0]
    used = [i for i, d in enumerate(detections) if d is not None and d.ok]
    if len(used) < opts.min_views:
        raise InputError(
            f"camera {name}: only {len(used)} good views of the board, need at least "
            f"{opts.min_views} (--min-views): record more views covering the whole image"
        )
    rejected: dict[int, str] = {}
    while True:
        if fisheye:
            K, D, rvecs, tvecs = _fisheye_intrinsics(board, detections, used, size, name)
        else:
            obj = [board.points[detections[i].ids].astype(np.float32) for i in used]
            img = [detections[i].image_points.astype(np.float32) for i in used]
            err, K, D, rvecs, tvecs, *_ = cv2.calibrateCameraExtended(
                obj, img, size, None, None, flags=flags, criteria=_CRITERIA
            )
        poses = {v: (np.ravel(r), np.ravel(t)) for v, r, t in zip(used, rvecs, tvecs)}
        errors = {}
        for v in used:
            cam = PinholeCamera(name, size, K, D.ravel(), *poses[v], fisheye=fisheye)
            errors[v] = rms(
                cam.project(board.points[detections[v].ids]) - detections[v].image_points
            )
        bad = _reject(errors, opts, opts.min_views, f"camera {name} intrinsics")
        if not bad:
            break
        rejected.update(bad)
        used = [v for v in used if v not in bad]
    all_res = np.concatenate(
        [
            PinholeCamera(name, size, K, D.ravel(), *poses[v], fisheye=fisheye).project(
                board.points[detections[v].ids]
            )
            - detections[v].image_points
            for v in used
        ]
    )
    return _Intrinsics(K, D.ravel(), rms(all_res), poses, used, rejected)


def _fisheye_intrinsics(board, detections, used, size, name):
    """``cv2.fisheye.calibrate`` on the views ``used``: (K, D, rvecs, tvecs)."""
    obj = [board.points[detections[i].ids].reshape(-1, 1, 3).astype(np.float64) for i in used]
    img = [detections[i].image_points.reshape(-1, 1, 2).astype(np.float64) for i in used]
    try:
        _, K, D, rvecs, tvecs = cv2.fisheye.calibrate(
            obj, img, size, None, None, flags=_FISHEYE_FLAGS, criteria=_CRITERIA
        )
    except cv2.error as exc:
        raise InputError(
            f"camera {name}: the fisheye solve failed ({str(exc).strip().splitlines()[-1]}); "
            "check that the lens is a fisheye (--model pinhole otherwise) and that the views "
            "show the board at several angles"
        ) from None
    return K, D, rvecs, tvecs


def camera_pair(names, sizes, intr, R, T, fisheye: bool) -> list[PinholeCamera]:
    """The two cameras of a stereo solve: camera 0 at the world origin, camera 1 at rotation
    ``R`` (3, 3) and translation ``T`` (3,) mm from it, each with its own intrinsics."""
    return [
        PinholeCamera(names[0], sizes[0], intr[0].K, intr[0].D, fisheye=fisheye),
        PinholeCamera(
            names[1],
            sizes[1],
            intr[1].K,
            intr[1].D,
            cv2.Rodrigues(R)[0].ravel(),
            T,
            fisheye=fisheye,
        ),
    ]


def calibrate_stereo(
    board: Board,
    left: list[ViewDetection | None],
    right: list[ViewDetection | None],
    intr: list[_Intrinsics],
    size: list[tuple[int, int]],
    names: list[str],
    opts: SolveOptions,
):
    """Extrinsics of the right camera relative to the left with intrinsics fixed.

    Returns (R (3, 3), T (3,) mm, stereo RMS px, {view: (rvec, tvec) board -> left camera},
    used views, rejected {view: reason}, not-shared {view: reason})."""
    need = max(3, opts.min_views // 2)
    candidates, skipped = [], {}
    for v in range(len(left)):
        if v not in intr[0].used or v not in intr[1].used:
            continue
        common = np.intersect1d(left[v].ids, right[v].ids)
        if common.size < opts.min_corners or _collinear(board.points[common]):
            skipped[v] = (
                f"only {common.size} corners seen by both cameras (need {opts.min_corners})"
            )
            continue
        candidates.append((v, common))
    if len(candidates) < need:
        raise InputError(
            f"cameras {names[0]} and {names[1]} are not connected through mutual observations: "
            f"only {len(candidates)} views show at least {opts.min_corners} common corners "
            "in both, "
            f"need {need}: record views where the board is seen by both cameras at once"
        )
    rejected: dict[int, str] = {}
    fisheye = opts.camera_model == "fisheye"
    while True:
        obj = [board.points[c].astype(np.float32) for _, c in candidates]
        p1 = [
            left[v].image_points[np.searchsorted(left[v].ids, c)].astype(np.float32)
            for v, c in candidates
        ]
        p2 = [
            right[v].image_points[np.searchsorted(right[v].ids, c)].astype(np.float32)
            for v, c in candidates
        ]
        if fisheye:
            R, T, rvecs, tvecs = _fisheye_stereo(
                obj, p1, p2, intr, [v for v, _ in candidates], candidates, board, left, right
            )
        else:
            out = cv2.stereoCalibrateExtended(
                obj,
                p1,
                p2,
                intr[0].K,
                intr[0].D,
                intr[1].K,
                intr[1].D,
                size[0],
                None,
                None,
                flags=cv2.CALIB_FIX_INTRINSIC,
                criteria=_CRITERIA,
            )
            _, _, _, _, _, R, T, _, _, rvecs, tvecs, _ = out
        T = np.ravel(T)
        poses = {v: (np.ravel(r), np.ravel(t)) for (v, _), r, t in zip(candidates, rvecs, tvecs)}
        cam0, cam1 = camera_pair(names, size, intr, R, T, fisheye)
        errors, res = {}, []
        for (v, c), a, b in zip(candidates, p1, p2):
            world = _board_to_world(board.points[c], *poses[v])
            r = np.concatenate([cam0.project(world) - a, cam1.project(world) - b])
            errors[v] = rms(r)
            res.append(r)
        bad = _reject(errors, opts, need, "stereo")
        if not bad:
            break
        rejected.update(bad)
        candidates = [(v, c) for v, c in candidates if v not in bad]
    return R, T, rms(np.concatenate(res)), poses, [v for v, _ in candidates], rejected, skipped


def _fisheye_stereo(obj, p1, p2, intr, views, candidates, board, left, right):
    """Right camera's pose relative to the left with fisheye intrinsics fixed: (R, T, rvecs,
    tvecs) as ``cv2.fisheye.stereoCalibrate`` returns them.

    ``cv2.fisheye.stereoCalibrate`` (OpenCV 5.1) fails when views have different numbers of
    corners, which partial AprilGrid/ChArUco views always do, so the same least-squares
    problem is solved here: start from the median of the per-view relative poses of the two
    single-camera solves, then minimise both cameras' reprojection residuals (px) over the
    relative pose and every board pose with ``scipy.optimize.least_squares``."""
    n = len(views)
    rel_r, rel_t = [], []
    for v in views:
        Rl, Rr = (cv2.Rodrigues(intr[k].poses[v][0])[0] for k in (0, 1))
        Rv = Rr @ Rl.T
        rel_r.append(cv2.Rodrigues(Rv)[0].ravel())
        rel_t.append(intr[1].poses[v][1] - Rv @ intr[0].poses[v][1])
    x0 = np.concatenate(
        [np.median(rel_r, axis=0), np.median(rel_t, axis=0)]
        + [np.concatenate(intr[0].poses[v]) for v in views]
    )
    P = np.concatenate([o.reshape(-1, 3) for o in obj]).astype(np.float64)
    m1 = np.concatenate([p.reshape(-1, 2) for p in p1]).astype(np.float64)
    m2 = np.concatenate([p.reshape(-1, 2) for p in p2]).astype(np.float64)
    vi = np.concatenate([np.full(len(o), k) for k, o in enumerate(obj)])
    intr_vec = [np.r_[np.diag(c.K)[:2], c.K[:2, 2], np.ravel(c.D)] for c in intr]

    def residuals(x):
        poses = x[6:].reshape(n, 6)
        Xl = np.einsum("nij,nj->ni", _rodrigues(poses[:, :3])[vi], P) + poses[vi, 3:]
        Xr = Xl @ _rodrigues(x[None, :3])[0].T + x[3:6]
        return np.concatenate(
            [
                (project_numpy(Xl, intr_vec[0], True) - m1).ravel(),
                (project_numpy(Xr, intr_vec[1], True) - m2).ravel(),
            ]
        )

    # Sparsity: each residual depends on its view's pose; the right camera's on R, T too.
    rows = np.arange(2 * len(P))
    A = np.zeros((4 * len(P), x0.size), dtype=bool)
    for half in (0, 1):
        r = rows + half * 2 * len(P)
        A[r[:, None], 6 + 6 * np.repeat(vi, 2)[:, None] + np.arange(6)] = True
        if half:
            A[r, :6] = True
    sol = least_squares(
        residuals, x0, jac_sparsity=A, method="trf", x_scale="jac", xtol=1e-12, ftol=1e-12
    )
    x = sol.x
    poses = x[6:].reshape(n, 6)
    R = cv2.Rodrigues(x[:3])[0]
    return R, x[3:6].copy(), list(poses[:, :3]), list(poses[:, 3:])


def _board_to_world(points, rvec, tvec):
    return points @ cv2.Rodrigues(np.asarray(rvec, float))[0].T + np.asarray(tvec, float)


# --- bundle adjustment ----------------------------------------------------------------------
def _rodrigues(r: np.ndarray) -> np.ndarray:
    """Vectorised Rodrigues: (n, 3) -> (n, 3, 3)."""
    theta = np.linalg.norm(r, axis=1)
    small = theta < 1e-12
    k = r / np.where(small, 1.0, theta)[:, None]
    K = np.zeros((len(r), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    R = np.eye(3)[None] + s * K + (1 - c) * (K @ K)
    R[small] = np.eye(3)
    return R


def project_numpy(Xc: np.ndarray, intr: np.ndarray, fisheye: bool = False) -> np.ndarray:
    """OpenCV projection of camera-frame points (n, 3) with ``intr = [fx, fy, cx, cy, d...]``
    (5, 8 or 12 distortion coefficients; 4 for ``fisheye``, as ``cv2.fisheye.projectPoints``),
    vectorised for the bundle adjustment."""
    fx, fy, cx, cy = intr[:4]
    if fisheye:
        k1, k2, k3, k4 = intr[4:8]
        x, y = Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2]
        r = np.hypot(x, y)
        theta = np.arctan(r)
        t2 = theta * theta
        theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        scale = np.where(r > 1e-12, theta_d / np.where(r > 1e-12, r, 1.0), 1.0)
        return np.column_stack([fx * x * scale + cx, fy * y * scale + cy])
    d = np.zeros(12)
    d[: len(intr) - 4] = intr[4:]
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d
    x, y = Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2]
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + r2 * (s1 + s2 * r2)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + r2 * (s3 + s4 * r2)
    return np.column_stack([fx * xd + cx, fy * yd + cy])


def bundle_adjust(
    board: Board,
    views: list[list[ViewDetection | None]],
    obs_used: list[list[int]],
    cams: list[PinholeCamera],
    board_poses: dict[int, tuple[np.ndarray, np.ndarray]],
):
    """Joint refinement of both cameras' intrinsics, the right camera's pose and every board
    pose, minimising all reprojection residuals (px).

    Parameters
    ----------
    views : per view, per camera detection.
    obs_used : per camera, the views whose corners enter the adjustment.
    cams : the two cameras (left at the origin) as starting point.
    board_poses : view -> (rvec, tvec) board -> left camera, starting point.

    Returns (cameras, board_poses, RMS px).
    """
    n_d = cams[0].distortions.size
    if n_d > 12:
        raise InputError(
            "--refine does not support the tilted model's tau_x/tau_y; "
            "use --distortion thin-prism or lower"
        )
    vlist = sorted(board_poses)
    vpos = {v: i for i, v in enumerate(vlist)}
    n_intr = 4 + n_d
    off_pose1 = 2 * n_intr
    off_views = off_pose1 + 6

    def intr_vec(c):
        K = c.matrix
        return np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], c.distortions])

    x0 = np.concatenate(
        [
            intr_vec(cams[0]),
            intr_vec(cams[1]),
            cams[1].rotation,
            cams[1].translation,
            np.concatenate([np.concatenate(board_poses[v]) for v in vlist]),
        ]
    )
    obs = []  # per camera: (view index in vlist, points (n,3), measured (n,2))
    for k in range(2):
        vi, P, m = [], [], []
        for v in obs_used[k]:
            if v not in vpos:
                continue
            d = views[v][k]
            vi.append(np.full(d.ids.size, vpos[v]))
            P.append(board.points[d.ids])
            m.append(d.image_points)
        obs.append((np.concatenate(vi), np.concatenate(P), np.concatenate(m)))

    def residuals(x):
        Rv = _rodrigues(x[off_views:].reshape(-1, 6)[:, :3])
        tv = x[off_views:].reshape(-1, 6)[:, 3:]
        out = []
        for k, (vi, P, m) in enumerate(obs):
            Xc = np.einsum("nij,nj->ni", Rv[vi], P) + tv[vi]
            if k == 1:
                R1 = _rodrigues(x[off_pose1 : off_pose1 + 3][None])[0]
                Xc = Xc @ R1.T + x[off_pose1 + 3 : off_pose1 + 6]
            intr = x[k * n_intr : (k + 1) * n_intr]
            out.append((project_numpy(Xc, intr, cams[k].fisheye) - m).ravel())
        return np.concatenate(out)

    # Sparsity: a residual depends on its camera's intrinsics, the right camera's pose (right
    # camera only) and its view's board pose.
    r_idx, c_idx, row = [], [], 0
    for k, (vi, _, _) in enumerate(obs):
        rows = row + np.arange(2 * len(vi))
        cols = [np.arange(k * n_intr, (k + 1) * n_intr)] + (
            [np.arange(off_pose1, off_pose1 + 6)] if k else []
        )
        for c in cols:
            r_idx.append(np.repeat(rows, c.size))
            c_idx.append(np.tile(c, rows.size))
        vcols = off_views + 6 * np.repeat(vi, 2)[:, None] + np.arange(6)[None]
        r_idx.append(np.repeat(rows, 6))
        c_idx.append(vcols.ravel())
        row += 2 * len(vi)
    r_idx, c_idx = np.concatenate(r_idx), np.concatenate(c_idx)
    A = coo_matrix((np.ones(r_idx.size, np.int8), (r_idx, c_idx)), shape=(row, x0.size)).tocsc()
    # Columns that touch disjoint rows (the same parameter of different views) are perturbed
    # together: ~30 residual evaluations per Jacobian whatever the number of views.
    groups = [np.array([c]) for c in range(off_views)] + [
        off_views + 6 * np.arange(len(vlist)) + j for j in range(6)
    ]

    A.sort_indices()

    def jacobian(x):
        f0 = residuals(x)
        data = np.empty(A.nnz)
        for cols in groups:
            h = 1e-7 * np.maximum(1.0, np.abs(x[cols]))
            xp = x.copy()
            xp[cols] += h
            df = residuals(xp) - f0
            for c, hc in zip(cols, h):
                sl = slice(A.indptr[c], A.indptr[c + 1])
                data[sl] = df[A.indices[sl]] / hc
        return csc_matrix((data, A.indices, A.indptr), shape=A.shape)

    # Block-Jacobi preconditioning: solve for z with x = x0 + M z, M = blockdiag(L_b^-T) from
    # the Cholesky factors of J^T J's diagonal blocks at the start (left camera's intrinsics;
    # right camera's intrinsics with its pose; each board pose). The blocks are where the
    # parameters correlate (focal vs distance, the distortion terms), which is what makes the
    # LSMR steps crawl without it; M keeps J's sparsity since it never mixes blocks.
    blocks = [np.arange(0, n_intr), np.arange(n_intr, off_views)] + [
        off_views + 6 * i + np.arange(6) for i in range(len(vlist))
    ]
    J0 = jacobian(x0)
    JtJ_diag = [(J0[:, b].T @ J0[:, b]).toarray() for b in blocks]
    mr, mc, mv = [], [], []
    for b, H in zip(blocks, JtJ_diag):
        H = H + np.eye(len(b)) * 1e-12 * max(np.trace(H), 1e-30)
        Minv = np.linalg.inv(np.linalg.cholesky(H)).T  # H^-1 = Minv Minv^T
        rr, cc = np.meshgrid(b, b, indexing="ij")
        mr.append(rr.ravel())
        mc.append(cc.ravel())
        mv.append(Minv.ravel())
    M = csc_matrix(
        (np.concatenate(mv), (np.concatenate(mr), np.concatenate(mc))), shape=(x0.size, x0.size)
    )

    # Converged when the cost changes by less than 1e-10 relatively: far below the noise.
    sol = least_squares(
        lambda z: residuals(x0 + M @ z),
        np.zeros(x0.size),
        jac=lambda z: (jacobian(x0 + M @ z) @ M).tocsc(),
        method="trf",
        tr_solver="lsmr",
        xtol=1e-10,
        ftol=1e-10,
        gtol=1e-10,
        max_nfev=100,
    )
    sol.x = x0 + M @ sol.x
    x = sol.x
    new = []
    for k, c in enumerate(cams):
        p = x[k * n_intr : (k + 1) * n_intr]
        K = np.array([[p[0], 0, p[2]], [0, p[1], p[3]], [0, 0, 1.0]])
        rot, tr = (
            (c.rotation, c.translation)
            if k == 0
            else (x[off_pose1 : off_pose1 + 3], x[off_pose1 + 3 : off_pose1 + 6])
        )
        new.append(PinholeCamera(c.name, c.size, K, p[4:], rot, tr, dict(c.extra), c.fisheye))
    poses = {
        v: (
            x[off_views + 6 * i : off_views + 6 * i + 3],
            x[off_views + 6 * i + 3 : off_views + 6 * i + 6],
        )
        for v, i in vpos.items()
    }
    return new, poses, rms(sol.fun)


# --- the whole rig --------------------------------------------------------------------------
def calibrate_rig(
    board: Board,
    views: list[list[ViewDetection | None]],
    names: list[str],
    sizes: list[tuple[int, int]],
    opts: SolveOptions | None = None,
) -> CalibrationResult:
    """Calibrate a two-camera rig from detections.

    Parameters
    ----------
    views : list (n_views) of [left, right] ViewDetection (None = no image for that camera).
    names, sizes : camera names and image sizes ``(width, height)``.

    Raises
    ------
    InputError
        No board found in any view, too few good views, cameras without common views, or a
        solution that is no usable rig (:mod:`geometry_checks`, e.g. the two cameras in one
        place because one camera's images were given twice).
    """
    opts = opts or SolveOptions()
    if opts.distortion not in MODELS:
        raise InputError(
            f"unknown distortion model {opts.distortion!r}; choose one of {', '.join(MODELS)}"
        )
    if opts.camera_model not in CAMERA_MODELS:
        raise InputError(
            f"unknown camera model {opts.camera_model!r}; choose one of {', '.join(CAMERA_MODELS)}"
        )
    fisheye = opts.camera_model == "fisheye"
    if len(names) != 2:
        raise InputError(f"stereo calibration needs exactly two cameras, got {len(names)}")
    per_cam = [[v[k] for v in views] for k in range(2)]
    if not any(d is not None and d.n_corners > 0 for cam in per_cam for d in cam):
        raise InputError(_no_board_message(board, views))
    intr = [calibrate_intrinsics(board, per_cam[k], sizes[k], names[k], opts) for k in range(2)]
    R, T, stereo_rms, poses, stereo_used, stereo_rejected, not_shared = calibrate_stereo(
        board, per_cam[0], per_cam[1], intr, sizes, names, opts
    )
    cams = camera_pair(names, sizes, intr, R, T, fisheye)
    method = (
        "per-camera cv2.fisheye.calibrate; cv2.fisheye.stereoCalibrate with CALIB_FIX_INTRINSIC"
        " (fisheye model)"
        if fisheye
        else "per-camera cv2.calibrateCamera; cv2.stereoCalibrate with CALIB_FIX_INTRINSIC"
        f" ({opts.distortion} distortion model)"
    )
    # Final-model board poses in the left camera frame: stereo views from the stereo solve,
    # single-camera views from that camera's own solve (mapped to the left frame for the right).
    obs_used = [[v for v in intr[k].used if v not in stereo_rejected] for k in range(2)]
    board_pose = dict(poses)
    for k in range(2):
        for v in obs_used[k]:
            if v in board_pose:
                continue
            rv, tv = intr[k].poses[v]
            if k == 0:
                board_pose[v] = (rv, tv)
            else:  # board -> right, then right -> left
                Rb = cv2.Rodrigues(rv)[0]
                Rl = R.T @ Rb
                board_pose[v] = (cv2.Rodrigues(Rl)[0].ravel(), R.T @ (tv - T))
    refined = None
    if opts.refine:
        cams, board_pose, refined = bundle_adjust(board, views, obs_used, cams, board_pose)
        method += "; joint bundle adjustment (scipy.optimize.least_squares)"
    # Per-view account in the final model.
    records, res_by_cam, coverage = [], [[], []], [[], []]
    for v, pair in enumerate(views):
        rec = ViewRecord(
            v,
            [d.source if d is not None else "" for d in pair],
            [d.n_corners if d is not None else 0 for d in pair],
        )
        if pair[0] is not None and pair[1] is not None:
            rec.common = int(np.intersect1d(pair[0].ids, pair[1].ids).size)
        rec.stereo = v in stereo_used
        for k, d in enumerate(pair):
            if d is None:
                rec.used.append(False)
                rec.reasons.append("no image")
                rec.rms_px.append(None)
                continue
            if not d.ok:
                reason = d.reason
            elif v in intr[k].rejected:
                reason = intr[k].rejected[v]
            elif v in stereo_rejected:
                reason = stereo_rejected[v]
            else:
                reason = ""
            use = not reason
            rec.used.append(use)
            rec.reasons.append(reason)
            if use:
                if not opts.refine and not rec.stereo:
                    res = (
                        PinholeCamera(
                            "c",
                            sizes[k],
                            cams[k].matrix,
                            cams[k].distortions,
                            *intr[k].poses[v],
                            fisheye=fisheye,
                        ).project(board.points[d.ids])
                        - d.image_points
                    )
                else:
                    res = (
                        cams[k].project(_board_to_world(board.points[d.ids], *board_pose[v]))
                        - d.image_points
                    )
                rec.rms_px.append(rms(res))
                res_by_cam[k].append(res)
                coverage[k].append(d.image_points)
            else:
                rec.rms_px.append(None)
        records.append(rec)
    for k in range(2):
        cams[k].extra = {
            "rms_reprojection_error_px": rms(np.concatenate(res_by_cam[k])),
            "intrinsic_rms_reprojection_error_px": intr[k].rms_px,
        }
    rig = StereoRig(cams, {})
    problems = rig_problems(rig)
    if problems:
        raise InputError(
            "the solved calibration is no usable rig: "
            + "; ".join(f"camera {names[i]} ({key}): {p}" for i, key, p in problems)
            + ". Check that the two inputs are the two cameras' views of the same board"
        )
    return CalibrationResult(
        rig,
        rms(np.concatenate(res_by_cam[0] + res_by_cam[1])),
        stereo_rms,
        [i.rms_px for i in intr],
        records,
        method,
        [np.concatenate(c) if c else np.zeros((0, 2)) for c in coverage],
        refined,
    )


def _no_board_message(board: Board, views) -> str:
    reasons = {}
    for pair in views:
        for d in pair:
            if d is not None and d.reason:
                reasons[d.reason] = reasons.get(d.reason, 0) + 1
    common = "; ".join(
        f"{r} ({n} images)" for r, n in sorted(reasons.items(), key=lambda x: -x[1])[:3]
    )
    return (
        f"no board found in any view with board file {board.path}: check its definition "
        f"(type, size, tag family/dictionary, rows and cols) against the printed board"
        + (f". Detector said: {common}" if common else "")
    )

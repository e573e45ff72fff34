"""Finding board corners in images, one view at a time, with an account of failures.

Every detector returns corners numbered by their **board-frame id** (see ``boards.py``), so
the two cameras can never disagree on which corner is which: stereo pairs are matched by id,
not by position in a list. Partial views are fine for AprilGrids and ChArUco boards (each tag
or marker identifies itself); a chessboard is only found when all its inner corners are in
view, and its orientation is fixed from the square colours.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass, field

import cv2
import numpy as np

from visemecap.calibration.boards import (
    APRILTAG_FAMILIES,
    AprilGrid,
    Board,
    CharucoBoard,
    Chessboard,
)

#: Default minimum number of corners for a view to be usable.
MIN_CORNERS = 8
#: cornerSubPix half-window as a fraction of the clean extent around a corner at the view's
#: smallest pixel scale (see :func:`_window`).
WINDOW_FRACTION = 0.3
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)


@dataclass
class ViewDetection:
    """Corners found in one image.

    Attributes
    ----------
    ids : (k,) int64
        Board ids of the corners found, ascending.
    image_points : (k, 2) float64
        Their pixel coordinates (OpenCV convention: pixel centres at integers).
    image_size : (int, int)
        ``(width, height)`` of the image.
    source : str
        Where the image came from (file name, ``video.mkv#frame``, ``session:camera#index``).
    reason : str
        Why the view is unusable, or "" when it is usable.
    warnings : list of str
        Things worth telling the user that did not make the view unusable.
    """

    ids: np.ndarray
    image_points: np.ndarray
    image_size: tuple[int, int]
    source: str = ""
    reason: str = ""
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.reason

    @property
    def n_corners(self) -> int:
        return int(self.ids.size)

    def object_points(self, board: Board) -> np.ndarray:
        """(k, 3) board-frame coordinates of the corners found, mm."""
        return board.points[self.ids]


def check_view(det: ViewDetection, board: Board, min_corners: int = MIN_CORNERS) -> ViewDetection:
    """Sort a detection by id and mark it unusable when it has fewer than ``min_corners``
    corners or they lie on one line (returns the same object)."""
    if det.ok:
        order = np.argsort(det.ids)
        det.ids, det.image_points = det.ids[order], det.image_points[order]
        if det.n_corners < min_corners:
            det.reason = f"only {det.n_corners} corners found, need at least {min_corners}"
        elif _collinear(board.points[det.ids]):
            det.reason = (
                f"the {det.n_corners} corners found lie on one line (no use for calibration)"
            )
    return det


def _empty(size, source, reason) -> ViewDetection:
    return ViewDetection(np.zeros(0, np.int64), np.zeros((0, 2)), size, source, reason)


class BoardDetector:
    """Detect one board's corners in grey images.

    Parameters
    ----------
    board : Board
    min_corners : int
        Views with fewer corners are marked unusable (``reason`` says so).
    """

    def __init__(self, board: Board, min_corners: int = MIN_CORNERS):
        self.board = board
        self.min_corners = int(min_corners)
        if isinstance(board, AprilGrid):
            self._detect = self._aprilgrid
            self._apriltag = _make_apriltag_detector(board)
            if board.symmetric_corners:
                self._aruco = cv2.aruco.ArucoDetector(
                    cv2.aruco.getPredefinedDictionary(APRILTAG_FAMILIES[board.family][0])
                )
                params = self._aruco.getDetectorParameters()
                params.markerBorderBits = int(board.border_bits)
                self._aruco.setDetectorParameters(params)
        elif isinstance(board, CharucoBoard):
            self._detect = self._charuco
            self._charuco_detector = cv2.aruco.CharucoDetector(board.cv_board())
        elif isinstance(board, Chessboard):
            self._detect = self._chessboard
        else:  # pragma: no cover - load_board only makes the three types
            raise TypeError(f"unknown board type {type(board).__name__}")

    def detect(self, image: np.ndarray, source: str = "") -> ViewDetection:
        """Find the board in ``image`` ((h, w) uint8, or (h, w, 3) BGR which is converted).

        Boards with ``inverted = true`` are looked for in the inverted image. When an AprilGrid
        or ChArUco board is not found, the image with black and white swapped is tried too; if
        the board is there, the view stays unusable and its reason says to fix ``inverted``
        in the board file (so a calibration never mixes the two and the printout matches)."""
        gray = _gray(image)
        size = (gray.shape[1], gray.shape[0])
        inverted = self.board.inverted
        det = self._detect(255 - gray if inverted else gray, size, source)
        if det.n_corners == 0 and not isinstance(self.board, Chessboard):
            other = self._detect(gray if inverted else 255 - gray, size, source)
            if other.n_corners >= self.min_corners:
                fix = (
                    "it is printed as usual, black on white; remove inverted = true from"
                    if inverted
                    else "it is printed white on black; set inverted = true in"
                )
                det.reason = (
                    "board found only in the image with black and white swapped "
                    f"({other.n_corners} corners): {fix} {self.board.path}"
                )
        return check_view(det, self.board, self.min_corners)

    # --- AprilGrid --------------------------------------------------------------------------
    def _aprilgrid(self, gray, size, source) -> ViewDetection:
        b: AprilGrid = self.board
        if b.symmetric_corners:
            return self._aprilgrid_symmetric(gray, size, source)
        with _quiet_c_stderr():
            tags = self._apriltag.detect(gray)
        if not tags:
            return _empty(size, source, f"no {b.family} tags found (border_bits={b.border_bits})")
        good = [t for t in tags if t.hamming <= 1]
        foreign = sorted(
            {t.tag_id for t in good if not (b.first_id <= t.tag_id < b.first_id + b.n_tags)}
        )
        good = [t for t in good if b.first_id <= t.tag_id < b.first_id + b.n_tags]
        warnings = []
        if foreign:
            msg = (
                f"tag ids {foreign[:10]} are not on this board (ids {b.first_id}.."
                f"{b.first_id + b.n_tags - 1}): check rows, cols, first_id and family in the board file"
            )
            if not good:
                return _empty(size, source, msg)
            warnings.append(msg)
        if not good:
            return _empty(
                size, source, f"{len(tags)} tag(s) found, all with too many bit errors to trust"
            )
        tag_index = np.array([t.tag_id - b.first_id for t in good])
        ids = b.tag_corner_ids(tag_index).ravel()
        # apriltag's corners run TL, TR, BR, BL of the printed tag; Kalibr's order is BL, BR, TR,
        # TL. apriltag puts pixel centres at +0.5, OpenCV at 0.
        pts = np.stack([t.corners[[3, 2, 1, 0]] for t in good]).reshape(-1, 2) - 0.5
        inside = _inside(pts, size, 1.0)
        return ViewDetection(
            ids[inside].astype(np.int64), pts[inside].astype(np.float64), size, source, "", warnings
        )

    def _aprilgrid_symmetric(self, gray, size, source) -> ViewDetection:
        """Kalibr grids with corner squares: the squares touch the tag borders, which hides the
        tags' outlines from the apriltag package's quad finder (it finds a fraction of them).
        OpenCV's ArUco detector with the same AprilTag dictionary and border width finds them;
        the corners, X-junctions here, are then refined with cornerSubPix."""
        b: AprilGrid = self.board
        corners, ids, _ = self._aruco.detectMarkers(gray)
        if ids is None or len(ids) == 0:
            return _empty(size, source, f"no {b.family} tags found (border_bits={b.border_bits})")
        tag_ids = ids.ravel()
        on_board = (tag_ids >= b.first_id) & (tag_ids < b.first_id + b.n_tags)
        warnings = []
        if not on_board.all():
            msg = (
                f"tag ids {sorted(set(tag_ids[~on_board].tolist()))[:10]} are not on this board (ids "
                f"{b.first_id}..{b.first_id + b.n_tags - 1}): check rows, cols, first_id and family"
            )
            if not on_board.any():
                return _empty(size, source, msg)
            warnings.append(msg)
        c = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)[on_board]
        # ArUco's corners run TL, TR, BR, BL of OpenCV's canonical marker, which Kalibr prints
        # turned by 180 degrees: Kalibr's BL, BR, TR, TL are ArUco's 1, 0, 3, 2.
        pts = c[:, [1, 0, 3, 2]].reshape(-1, 2)
        pid = b.tag_corner_ids(tag_ids[on_board] - b.first_id).ravel()
        inside = _inside(pts, size, 1.0)
        pid, pts = pid[inside], pts[inside]
        if len(pts):
            win = _window(pts, pid, b)
            refined = _subpix(gray, pts, win)
            # A corner that wandered more than half the window went to another junction.
            keep = np.linalg.norm(refined - pts, axis=1) <= 0.5 * win
            pid, pts = pid[keep], refined[keep]
        return ViewDetection(pid.astype(np.int64), pts, size, source, "", warnings)

    # --- ChArUco ----------------------------------------------------------------------------
    def _charuco(self, gray, size, source) -> ViewDetection:
        corners, ids, marker_corners, marker_ids = self._charuco_detector.detectBoard(gray)
        b: CharucoBoard = self.board
        if marker_ids is None or len(marker_ids) == 0:
            return _empty(size, source, f"no {b.dictionary} markers found")
        if ids is None or len(ids) == 0:
            hint = (
                " (for boards with an even row count printed by OpenCV < 4.6 or calib.io, set "
                "legacy_pattern = true)"
                if b.rows % 2 == 0
                else ""
            )
            return _empty(
                size,
                source,
                f"{len(marker_ids)} markers found but no ChArUco corners: "
                f"check rows, cols, square_mm, marker_mm and dictionary{hint}",
            )
        pts = corners.reshape(-1, 2).astype(np.float64)
        ids = ids.ravel().astype(np.int64)
        inside = _inside(pts, size, 1.0)
        ids, pts = ids[inside], pts[inside]
        if len(pts):
            # Re-refine with a window that stays inside the white gap around the markers.
            pts = _subpix(gray, pts, _window(pts, ids, b))
        return ViewDetection(ids, pts, size, source)

    # --- chessboard -------------------------------------------------------------------------
    def _chessboard(self, gray, size, source) -> ViewDetection:
        b: Chessboard = self.board
        pattern = (b.inner_cols, b.inner_rows)
        flags = (
            cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
        )
        found, corners = cv2.findChessboardCorners(gray, pattern, flags=flags)
        if not found:
            return _empty(
                size,
                source,
                f"no {pattern[0]}x{pattern[1]} chessboard found (every inner corner "
                "must be in view; check inner_corners in the board file)",
            )
        grid = corners.reshape(b.inner_rows, b.inner_cols, 2).astype(np.float64)
        grid = _orient_chessboard(gray, grid)
        pts = grid.reshape(-1, 2)
        ids = np.arange(pts.shape[0], dtype=np.int64)
        pts = _subpix(gray, pts, _window(pts, ids, b))
        return ViewDetection(ids, pts, size, source)


@contextlib.contextmanager
def _quiet_c_stderr():
    """Silence the apriltag C library's diagnostics ("count < 8 :(" for every rejected quad),
    which it prints straight to file descriptor 2, while it runs."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable fd 2 (e.g. some embedded interpreters)
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _make_apriltag_detector(board: AprilGrid):
    import apriltag

    # The wrapper's `border` option never reaches the C library (it sets a Python attribute),
    # so add the family ourselves with the board's border width.
    det = apriltag.Detector(apriltag.DetectorOptions(families=[], nthreads=1, refine_edges=True))
    fam = det.libc.apriltag_family_create(board.family.encode("ascii"))
    if not fam:
        raise ValueError(f"apriltag library does not know family {board.family}")
    fam.contents.black_border = int(board.border_bits)
    det.libc.apriltag_detector_add_family(det.tag_detector, fam)
    assert board.family in APRILTAG_FAMILIES
    return det


def _orient_chessboard(gray: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Fix the corner order of a (rows, cols, 2) chessboard grid to the board frame.

    OpenCV may return the grid mirrored or turned by 180 degrees. Mirroring is undone from the
    handedness (the board is seen from its printed side); the half turn from the colour of the
    square between corners (0,0) and (1,1), which is black on our boards."""
    a, c = grid[0, 1] - grid[0, 0], grid[1, 0] - grid[0, 0]
    if a[0] * c[1] - a[1] * c[0] < 0:
        grid = grid[:, ::-1]
    first = _patch_mean(gray, grid[:2, :2].reshape(-1, 2).mean(axis=0))
    second = _patch_mean(gray, grid[:2, 1:3].reshape(-1, 2).mean(axis=0))
    if first > second:
        grid = grid[::-1, ::-1]
    return np.ascontiguousarray(grid)


def _patch_mean(gray, centre) -> float:
    return float(cv2.getRectSubPix(gray, (3, 3), (float(centre[0]), float(centre[1]))).mean())


def _window(pts: np.ndarray, ids: np.ndarray, board: Board) -> int:
    """cornerSubPix half-window for one view, px.

    ``WINDOW_FRACTION`` of the board's clean extent around a corner (``subpix_extent_mm``)
    at the view's *smallest* pixel scale: the scale along the most foreshortened pair of
    neighbouring corners, so the window stays clear of the next feature everywhere in the
    view. On real 640x480 chessboard photographs with 20-45 px squares the RMS reprojection
    error is flat for 0.25-0.35 of the smallest spacing and doubles at a fixed 11 px
    half-window (OpenCV's usual recipe), which reaches neighbouring squares on oblique views
    and biases the focal length (docs/calibration.md, "Sub-pixel window")."""
    if len(pts) < 2:
        return 3
    obj = board.points[ids, :2]
    # Pixel scale from the pairs of corners closest in the board.
    d_obj = np.linalg.norm(obj[:, None] - obj[None], axis=2)
    d_img = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    np.fill_diagonal(d_obj, np.inf)
    near = d_obj <= board.corner_spacing_mm() * 1.01
    if not near.any():
        return 3
    scale = np.min(d_img[near] / d_obj[near])  # px per mm, most foreshortened direction
    return int(np.clip(np.floor(WINDOW_FRACTION * scale * board.subpix_extent_mm()), 2, 15))


def _subpix(gray: np.ndarray, pts: np.ndarray, half_window: int) -> np.ndarray:
    c = np.ascontiguousarray(pts, dtype=np.float32).reshape(-1, 1, 2)
    c = cv2.cornerSubPix(gray, c, (half_window, half_window), (-1, -1), _SUBPIX_CRITERIA)
    return c.reshape(-1, 2).astype(np.float64)


def _inside(pts: np.ndarray, size, margin: float) -> np.ndarray:
    """(k,) bool: points at least ``margin`` px inside the image."""
    w, h = size
    return (
        (pts[:, 0] >= margin - 0.5)
        & (pts[:, 0] <= w - 0.5 - margin)
        & (pts[:, 1] >= margin - 0.5)
        & (pts[:, 1] <= h - 0.5 - margin)
    )


def _collinear(obj: np.ndarray) -> bool:
    """True if the board points (k, 3) do not span a plane."""
    if len(obj) < 3:
        return True
    centred = obj[:, :2] - obj[:, :2].mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    return bool(s[1] < 1e-6 * max(s[0], 1e-12))


def _gray(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)

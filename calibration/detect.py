"""Finding board corners in images, one view at a time, with an account of failures.

Every detector returns corners numbered by their **board-frame id** (see ``boards.py``), so
the two cameras can never disagree on which corner is which: stereo pairs are matched by id,
not by position in a list. Partial views are fine for AprilGrids and ChArUco boards (each tag
or marker identifies itself); a chessboard is only found when all its inner corners are in
view, and its orientation is fixed from the square colours. A dot grid, too, is only found
whole; its dots are numbered by how the grid lies in the image (:func:`_orient_dot_grid`).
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
    CircleGrid,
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
        elif isinstance(board, CircleGrid):
            self._detect = self._circlegrid
        else:  # pragma: no cover - load_board only makes the four types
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
        if det.n_corners == 0 and isinstance(self.board, (AprilGrid, CharucoBoard)):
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
                f"{b.first_id + b.n_tags - 1}): check rows, cols, first_id and family in the "
                "board file"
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
        OpenCV's ArUco detector with the same AprilTag dictionary and border width finds some
        of them (about 40 % on rendered views, some corners a few px off); their corners,
        X-junctions here, are refined with cornerSubPix, and the grid is then grown from them
        to the neighbouring tags (:func:`_grow_kalibr_grid`)."""
        b: AprilGrid = self.board
        corners, ids, _ = self._aruco.detectMarkers(gray)
        if ids is None or len(ids) == 0:
            return _empty(size, source, f"no {b.family} tags found (border_bits={b.border_bits})")
        tag_ids = ids.ravel()
        on_board = (tag_ids >= b.first_id) & (tag_ids < b.first_id + b.n_tags)
        warnings = []
        if not on_board.all():
            msg = (
                f"tag ids {sorted(set(tag_ids[~on_board].tolist()))[:10]} "
                "are not on this board (ids "
                f"{b.first_id}..{b.first_id + b.n_tags - 1}): check rows, cols, first_id and family"
            )
            if not on_board.any():
                return _empty(size, source, msg)
            warnings.append(msg)
        c = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)[on_board]
        # ArUco's corners are a few px off where the corner squares touch: take them from lines
        # fitted to the middle of the tags' edges instead (drop tags whose edges are unclear).
        edged = [_quad_from_edges(gray, q) for q in c]
        good = np.array([q is not None for q in edged], dtype=bool)
        if not good.any():
            return _empty(size, source, f"{len(c)} {b.family} tags found but none with clear edges")
        c = np.stack([q for q in edged if q is not None])
        tag_ids = tag_ids[on_board][good]
        on_board = np.ones(len(tag_ids), dtype=bool)
        # ArUco's corners run TL, TR, BR, BL of OpenCV's canonical marker, which Kalibr prints
        # turned by 180 degrees: Kalibr's BL, BR, TR, TL are ArUco's 1, 0, 3, 2.
        pts = c[:, [1, 0, 3, 2]].reshape(-1, 2)
        pid = b.tag_corner_ids(tag_ids[on_board] - b.first_id).ravel()
        inside = _inside(pts, size, 1.0)
        pid, pts = pid[inside], pts[inside]
        if len(pts):
            # Pixel scale from the tags' shortest sides: some ArUco corners are a few px off
            # here, which would shrink a scale taken from the 9 mm gaps between tags.
            sides = np.linalg.norm(c - np.roll(c, 1, axis=1), axis=2).min(axis=1)
            scale = float(sides.min()) / b.tag_size_mm
            win = int(np.clip(np.floor(WINDOW_FRACTION * scale * b.subpix_extent_mm()), 2, 15))
            refined = _subpix(gray, pts, win)
            # A corner that wandered more than half the window went to another junction.
            keep = np.linalg.norm(refined - pts, axis=1) <= 0.5 * win
            pid, pts = _grow_kalibr_grid(gray, b, pid[keep], refined[keep], win)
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

    # --- dot grid ---------------------------------------------------------------------------
    def _circlegrid(self, gray, size, source) -> ViewDetection:
        """OpenCV's ``findCirclesGrid`` (symmetric grid), then, where it fails, its clustering
        variant, which copes better with strong perspective. Either may report a grid with
        repeated or folded dots on oblique views (:func:`_dot_grid_problem`): such a grid is
        not used."""
        b: CircleGrid = self.board
        pattern = (b.cols, b.rows)
        blobs = _dot_detector(size, b.n_points)
        problem = ""
        for extra in (0, cv2.CALIB_CB_CLUSTERING):
            found, centres = cv2.findCirclesGrid(
                gray, pattern, flags=cv2.CALIB_CB_SYMMETRIC_GRID | extra, blobDetector=blobs
            )
            if not found:
                continue
            grid = centres.reshape(b.rows, b.cols, 2).astype(np.float64)
            problem = _dot_grid_problem(grid)
            if not problem:
                grid = _orient_dot_grid(grid)
                pts = grid.reshape(-1, 2)
                return ViewDetection(np.arange(pts.shape[0], dtype=np.int64), pts, size, source)
        if problem:
            return _empty(size, source, f"{pattern[0]}x{pattern[1]} dot grid found but {problem}")
        return _empty(
            size,
            source,
            f"no {pattern[0]}x{pattern[1]} dot grid found (every dot must be in view, "
            "dark dots on light paper; check dots in the board file)",
        )


def _dot_grid_problem(grid: np.ndarray) -> str:
    """Why a (rows, cols, 2) grid from ``findCirclesGrid`` cannot be right, or "": two grid
    positions on the same dot, or a row or column that turns back on itself (the steps
    between neighbours along it pointing more than 90 degrees apart)."""
    pts = grid.reshape(-1, 2)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    np.fill_diagonal(d, np.inf)
    # (lines, steps, 2): steps between neighbours along each row, then along each column.
    steps = [grid[:, 1:] - grid[:, :-1], (grid[1:] - grid[:-1]).transpose(1, 0, 2)]
    typical = float(np.median(np.concatenate([np.linalg.norm(s, axis=-1).ravel() for s in steps])))
    if d.min() < 0.5 * typical:
        return "with several grid positions on the same dot (an oblique view OpenCV misread)"
    if any((np.sum(s[:, 1:] * s[:, :-1], axis=-1) <= 0).any() for s in steps):
        return "folded (a row or column turns back; an oblique view OpenCV misread)"
    return ""


def _dot_detector(size: tuple[int, int], n_dots: int) -> cv2.SimpleBlobDetector:
    """OpenCV's blob detector for dark dots of any size a whole grid can have in the image:
    its default area range (25-5000 px²) misses dots wider than 80 px, i.e. a board held
    close to a high-resolution camera. A dot covers at most its share of the image."""
    p = cv2.SimpleBlobDetector_Params()
    p.filterByColor, p.blobColor = True, 0
    p.filterByArea = True
    p.minArea = 9.0  # dots narrower than ~3 px have no reliable centre
    p.maxArea = float(size[0] * size[1]) / n_dots
    return cv2.SimpleBlobDetector_create(p)


def _orient_dot_grid(grid: np.ndarray) -> np.ndarray:
    """Number a (rows, cols, 2) dot grid as the board frame: seen from its printed side
    (x cross y pointing into the board, as for the chessboard), and, of the orders the grid's
    symmetry allows (a half turn; quarter turns too when square), the one whose rows run
    closest to the image's +x direction. Two cameras seeing the board the same way up thus
    give each dot the same id."""
    a, c = grid[0, -1] - grid[0, 0], grid[-1, 0] - grid[0, 0]
    if a[0] * c[1] - a[1] * c[0] < 0:
        grid = grid[:, ::-1]
    turns = (0, 1, 2, 3) if grid.shape[0] == grid.shape[1] else (0, 2)
    candidates = [np.rot90(grid, k, axes=(0, 1)) for k in turns]

    def rightwards(g):
        d = (g[:, 1:] - g[:, :-1]).reshape(-1, 2).mean(axis=0)
        return d[0] / max(float(np.linalg.norm(d)), 1e-12)

    return np.ascontiguousarray(max(candidates, key=rightwards))


def _quad_from_edges(gray: np.ndarray, quad: np.ndarray) -> np.ndarray | None:
    """Corners (4, 2) of a dark tag on light paper from lines fitted to the middle 60 % of
    each edge: at 12 points per edge the 50 % grey crossing nearest to the guess, found along
    the edge normal within 4 px. None when an edge has fewer than 6 clear crossings."""
    img = gray.astype(np.float32)
    centre = quad.mean(axis=0)
    steps = np.arange(-4.0, 4.01, 0.25)
    lines = []
    for k in range(4):
        a, b = quad[k], quad[(k + 1) % 4]
        d = b - a
        t = d / np.linalg.norm(d)
        nrm = np.array([-t[1], t[0]])
        if np.dot(nrm, (a + b) / 2 - centre) < 0:
            nrm = -nrm  # outwards, dark to light
        base = a + np.linspace(0.2, 0.8, 12)[:, None] * d
        P = (base[:, None, :] + steps[None, :, None] * nrm).astype(np.float32)
        prof = cv2.remap(img, P[..., 0], P[..., 1], cv2.INTER_LINEAR)
        lo, hi = prof.min(axis=1, keepdims=True), prof.max(axis=1, keepdims=True)
        mid = (lo + hi) / 2
        up = (prof[:, :-1] < mid) & (prof[:, 1:] >= mid) & (hi - lo >= 20)
        pts = []
        for r in np.flatnonzero(up.any(axis=1)):
            cand = np.flatnonzero(up[r])
            i = cand[np.argmin(np.abs(steps[cand]))]
            f = (mid[r, 0] - prof[r, i]) / (prof[r, i + 1] - prof[r, i])
            pts.append(P[r, i] + (P[r, i + 1] - P[r, i]) * f)
        if len(pts) < 6:
            return None
        vx, vy, x0, y0 = cv2.fitLine(np.float32(pts), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
        lines.append((np.array([x0, y0]), np.array([vx, vy])))
    out = np.empty((4, 2))
    for k in range(4):  # corner k joins edge k-1 (ending there) and edge k (starting there)
        (p1, d1), (p2, d2) = lines[k - 1], lines[k]
        A = np.column_stack([d1, -d2])
        if abs(np.linalg.det(A)) < 1e-6:
            return None
        s1 = np.linalg.solve(A, p2 - p1)[0]
        out[k] = p1 + s1 * d1
    if np.linalg.norm(out - quad, axis=1).max() > 5.0:
        return None
    return out


_UNIT_SQUARE = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)  # BL, BR, TR, TL
_NEIGHBOURS = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def _grow_kalibr_grid(gray, board: AprilGrid, pid, pts, win: int):
    """Add the tags next to those found, one ring at a time, on a Kalibr grid with corner
    squares (whose corners are X-junctions that cornerSubPix finds precisely).

    A missing tag's corners are predicted from a found neighbour's homography (tag units,
    one pitch away, diagonals too), refined with cornerSubPix, and the tag is accepted only
    when every corner stayed within half the window and its bits, sampled through the refined
    corners, match the code of the tag expected there (at most 5 % of the cells differ). Returns
    (ids (k,), px (k, 2)) with the new corners appended."""
    corners = dict(zip(pid.tolist(), pts))
    h, w = gray.shape
    pitch = 1.0 + board.tag_spacing
    all_ids = board.tag_corner_ids(np.arange(board.n_tags))
    tried: set[tuple[int, int]] = set()  # (from, to) predictions made
    grew = True
    while grew:
        grew = False
        complete = [t for t in range(board.n_tags) if all(i in corners for i in all_ids[t])]
        for t in complete:
            H = cv2.getPerspectiveTransform(
                _UNIT_SQUARE, np.float32([corners[i] for i in all_ids[t]])
            )
            r, c = divmod(t, board.cols)
            for dr, dc in _NEIGHBOURS:
                rr, cc = r + dr, c + dc
                n = rr * board.cols + cc
                if not (0 <= rr < board.rows and 0 <= cc < board.cols) or (t, n) in tried:
                    continue
                if all(i in corners for i in all_ids[n]):
                    continue
                tried.add((t, n))
                guess = (_UNIT_SQUARE + np.float32([dc, dr]) * pitch).reshape(-1, 1, 2)
                guess = cv2.perspectiveTransform(guess, H).reshape(-1, 2).astype(np.float64)
                m = win + 2
                if not (
                    (guess >= m).all()
                    and (guess[:, 0] < w - m).all()
                    and (guess[:, 1] < h - m).all()
                ):
                    continue
                refined = _subpix(gray, guess, win)
                if np.linalg.norm(refined - guess, axis=1).max() > 0.5 * win:
                    continue
                if not _tag_bits_match(gray, board, n, refined):
                    continue
                corners.update(zip(all_ids[n].tolist(), refined))
                grew = True
    ids = np.array(sorted(corners), dtype=np.int64)
    return ids, np.array([corners[i] for i in ids.tolist()]).reshape(-1, 2)


def _tag_bits_match(gray, board: AprilGrid, tag: int, quad: np.ndarray) -> bool:
    """True if the cells of the tag inside ``quad`` ((4, 2) px, Kalibr order BL, BR, TR, TL)
    read as the code of tag index ``tag``: at most 5 % of the cells differ from it, with at
    least 20 grey levels between its black and white cells."""
    expected = board.tag_bits(board.first_id + tag)  # row 0 at the top, True = black
    n = expected.shape[0]
    j, i = np.meshgrid(np.arange(n), np.arange(n))
    unit = np.stack([(j + 0.5) / n, 1.0 - (i + 0.5) / n], axis=-1).reshape(-1, 1, 2)
    H = cv2.getPerspectiveTransform(_UNIT_SQUARE, quad.astype(np.float32))
    xy = cv2.perspectiveTransform(unit.astype(np.float32), H).reshape(1, -1, 2)
    v = cv2.remap(gray, xy[..., 0], xy[..., 1], cv2.INTER_LINEAR).ravel().astype(np.float64)
    e = expected.ravel()
    dark, light = v[e].mean(), v[~e].mean()
    if light - dark < 20:
        return False
    return int(np.sum((v < 0.5 * (dark + light)) != e)) <= max(1, e.size // 20)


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

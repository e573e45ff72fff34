"""Calibration boards defined in TOML: AprilTag grids (Kalibr convention), ChArUco, chessboards,
dot grids.

A board knows its corner points in its own frame (mm, z = 0 on the board), numbered by a
board-frame id, and the black rectangles that draw it. Detectors report board ids, so a
corner can never be confused with another one between the two cameras.

Each type's keys are declared once below (:class:`AprilGridSpec`, :class:`CharucoSpec`,
:class:`ChessboardSpec`, :class:`CircleGridSpec`: type, range, default, meaning);
``docs/calibration.md`` lists them, generated from these declarations. A board reads its
spec's keys as its own attributes (``board.rows``), so a new key is one line in its spec.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np
from msgspec.structs import replace

from visemecap.config_files import (
    Table,
    choice,
    decode_table,
    flag,
    integer,
    invalid,
    number,
    pair,
    read_toml,
    text,
)
from visemecap.errors import InputError
from visemecap.paths import CONFIGS

BOARDS_DIR = CONFIGS / "boards"

#: AprilTag families: OpenCV dictionary (used to draw them) and data bits per side.
APRILTAG_FAMILIES = {
    "tag36h11": (cv2.aruco.DICT_APRILTAG_36h11, 6),
    "tag36h10": (cv2.aruco.DICT_APRILTAG_36h10, 6),
    "tag25h9": (cv2.aruco.DICT_APRILTAG_25h9, 5),
    "tag16h5": (cv2.aruco.DICT_APRILTAG_16h5, 4),
}


def _n_codes(dict_id: int) -> int:
    return int(cv2.aruco.getPredefinedDictionary(dict_id).bytesList.shape[0])


class BoardSpec(Table, kw_only=True):
    """Keys every board type takes (``type`` selects the type)."""

    name: text("human-readable name (default: from type and size)") | None = None
    margin_mm: number(0, 1000, "white margin when printed, mm (default: from size)") | None = None


class AprilGridSpec(BoardSpec, kw_only=True, tag_field="type", tag="aprilgrid"):
    """``type = "aprilgrid"``: a Kalibr AprilGrid."""

    family: choice(*APRILTAG_FAMILIES, doc="AprilTag family") = "tag36h11"
    cols: integer(1, 1000, "tags across (Kalibr tagCols)")
    rows: integer(1, 1000, "tags up (Kalibr tagRows)")
    tag_size_mm: number(0, 10_000, "tag edge to edge, black border included, mm", above=True)
    tag_spacing: number(0, 1, "gap between tags as a ratio of the tag size") = 0.3
    border_bits: integer(1, 8, "black border width in bits; Kalibr prints 2") = 2
    first_id: integer(0, 100_000, "id of the bottom-left tag") = 0
    symmetric_corners: flag("Kalibr's small black squares in the gaps at tag corners") = True
    inverted: flag("printed white on black (see Inverted boards below)") = False

    def __post_init__(self):
        n = self.rows * self.cols
        if n < 2:
            invalid("rows", "rows * cols >= 2 tags", self.rows)
        codes = _n_codes(APRILTAG_FAMILIES[self.family][0])
        if self.first_id + n > codes:
            invalid(
                "rows",
                f"at most {codes - self.first_id} tags for {self.family} from id "
                f"{self.first_id} (rows * cols)",
                n,
            )


class CharucoSpec(BoardSpec, kw_only=True, tag_field="type", tag="charuco"):
    """``type = "charuco"``: an OpenCV ChArUco board."""

    cols: integer(2, 1000, "squares across")
    rows: integer(2, 1000, "squares down")
    square_mm: number(0, 10_000, "chessboard square side, mm", above=True)
    marker_mm: number(0, 10_000, "marker side, mm (smaller than square_mm)", above=True)
    dictionary: text("a cv2.aruco DICT_* name", pattern=r"^DICT_\w+$") = "DICT_4X4_50"
    legacy_pattern: flag("OpenCV < 4.6 / calib.io layout for even row counts") = False
    inverted: flag("white markers on black squares (see Inverted boards below)") = False

    def __post_init__(self):
        if self.marker_mm >= self.square_mm:
            invalid("marker_mm", f"smaller than square_mm ({self.square_mm:g})", self.marker_mm)
        dict_id = getattr(cv2.aruco, self.dictionary, None)
        if not isinstance(dict_id, int):
            names = ", ".join(sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_")))
            invalid("dictionary", f"one of {names}", self.dictionary)
        n_markers = (self.rows * self.cols) // 2
        if n_markers > _n_codes(dict_id):
            invalid(
                "dictionary", f"a dictionary with at least {n_markers} markers", self.dictionary
            )


class ChessboardSpec(BoardSpec, kw_only=True, tag_field="type", tag="chessboard"):
    """``type = "chessboard"``."""

    inner_corners: pair(integer(2, 1000), "[cols, rows] of inner corners: one odd, one even")
    square_mm: number(0, 10_000, "square side, mm", above=True)

    def __post_init__(self):
        if sum(self.inner_corners) % 2 == 0:
            invalid(
                "inner_corners",
                "one odd and one even count (so the corner order cannot "
                "flip by 180 degrees between views or cameras)",
                list(self.inner_corners),
            )


class CircleGridSpec(BoardSpec, kw_only=True, tag_field="type", tag="circlegrid"):
    """``type = "circlegrid"``: a symmetric grid of black dots on white (OpenCV's
    ``findCirclesGrid`` with ``CALIB_CB_SYMMETRIC_GRID``)."""

    dots: pair(integer(3, 1000), "[cols, rows] of dots: dots across, dots down")
    spacing_mm: number(0, 10_000, "distance between neighbouring dot centres, mm", above=True)
    diameter_mm: number(0, 10_000, "dot diameter, mm (smaller than spacing_mm)", above=True)

    def __post_init__(self):
        if self.diameter_mm >= self.spacing_mm:
            invalid(
                "diameter_mm",
                f"smaller than spacing_mm ({self.spacing_mm:g}), so that the dots do not touch",
                self.diameter_mm,
            )


#: What a board file may be: the ``type`` key picks the spec.
BoardFile = AprilGridSpec | CharucoSpec | ChessboardSpec | CircleGridSpec


@dataclass(frozen=True, eq=False)
class Board:
    """Common part of every board.

    Attributes
    ----------
    type : str
        ``"aprilgrid"``, ``"charuco"``, ``"chessboard"`` or ``"circlegrid"``.
    name : str
        Human-readable name.
    path : str or None
        The TOML file it came from.
    definition : dict
        The TOML keys as read (stored in calibration results).
    points : (n_points, 3) array
        Corner positions in the board frame, mm, z = 0; row i is board id i.
    pattern_size_mm : (float, float)
        Width and height of the printed pattern (black extent), mm.
    margin_mm : float
        White margin to print around the pattern, mm.
    spec : BoardSpec
        The validated keys of the definition; each reads as an attribute of the board
        (``board.rows`` is ``board.spec.rows``).
    """

    type: str
    name: str
    path: str | None
    definition: dict[str, Any]
    points: np.ndarray = field(repr=False)
    pattern_size_mm: tuple[float, float]
    margin_mm: float
    spec: BoardSpec = field(repr=False)

    def __getattr__(self, key: str):
        # Only reached for names the board itself lacks: the keys of its spec.
        spec = self.__dict__.get("spec")
        if spec is not None and key in type(spec).__struct_fields__:
            return getattr(spec, key)
        raise AttributeError(f"{type(self).__name__} has no attribute {key!r}")

    #: Sign of the board-frame z axis on the printed side: +1 if z points out of the print
    #: towards the viewer (Kalibr), -1 if into the board (OpenCV).
    front_z: ClassVar[int] = -1

    @property
    def inverted(self) -> bool:
        """Printed with black and white swapped inside the pattern (white markers on black
        squares; the margin stays white paper). AprilGrid and ChArUco only."""
        return bool(getattr(self.spec, "inverted", False))

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    def to_pattern(self, xy: np.ndarray) -> np.ndarray:
        """Board-frame (..., 2) mm -> pattern coordinates (..., 2) mm (origin top-left of the
        pattern, x right, y down, as printed)."""
        raise NotImplementedError

    def rectangles(self) -> np.ndarray:
        """(m, 4) black rectangles ``[x, y, width, height]`` in pattern mm."""
        raise NotImplementedError

    def circles(self) -> np.ndarray:
        """(m, 3) black discs ``[x, y, radius]`` (centre and radius) in pattern mm."""
        return np.zeros((0, 3))

    def corner_spacing_mm(self) -> float:
        """Smallest distance between neighbouring corners, mm (sizes sub-pixel windows)."""
        raise NotImplementedError

    def subpix_extent_mm(self) -> float:
        """Distance from a corner to the nearest other feature (corner, marker edge), mm."""
        return self.corner_spacing_mm()

    def describe(self) -> list[str]:
        """The definition as ``key = value`` lines (printed in the board's margin)."""
        lines = []
        for k, v in self.definition.items():
            lines.append(f"{k} = {v!r}" if isinstance(v, str) else f"{k} = {v}")
        return lines


@dataclass(frozen=True, eq=False)
class AprilGrid(Board):
    """Kalibr AprilGrid. Board frame as Kalibr's: origin at the bottom-left corner of the
    bottom-left tag, x to the right, y up (as printed), z out of the board. Corner ids follow
    Kalibr: the corner grid has ``2*rows`` rows and ``2*cols`` columns, id = r * 2*cols + c
    counted from the bottom-left corner."""

    front_z: ClassVar[int] = +1

    @property
    def n_tags(self) -> int:
        return self.rows * self.cols

    @property
    def _pitch(self) -> float:
        return self.tag_size_mm * (1.0 + self.tag_spacing)

    @property
    def _offset(self) -> float:
        return self.tag_spacing * self.tag_size_mm if self.symmetric_corners else 0.0

    def tag_corner_ids(self, tag_index: np.ndarray) -> np.ndarray:
        """(k,) tag indices (id - first_id) -> (k, 4) corner ids in Kalibr order BL, BR, TR, TL."""
        t = np.asarray(tag_index, dtype=np.int64)
        tr, tc = t // self.cols, t % self.cols
        r0, c0 = 2 * tr, 2 * tc
        w = 2 * self.cols
        return np.stack(
            [r0 * w + c0, r0 * w + c0 + 1, (r0 + 1) * w + c0 + 1, (r0 + 1) * w + c0], axis=1
        )

    def to_pattern(self, xy):
        xy = np.asarray(xy, dtype=np.float64)
        h_grid = (
            self.rows * self.tag_size_mm + (self.rows - 1) * self.tag_spacing * self.tag_size_mm
        )
        o = self._offset
        return np.stack([xy[..., 0] + o, h_grid + o - xy[..., 1]], axis=-1)

    def tag_bits(self, tag_id: int) -> np.ndarray:
        """(n, n) bool, True = black, as printed (row 0 at the top): Kalibr's orientation,
        which is OpenCV's canonical marker image turned by 180 degrees."""
        dict_id, d = APRILTAG_FAMILIES[self.family]
        dictionary = cv2.aruco.getPredefinedDictionary(dict_id)
        n = d + 2 * self.border_bits
        img = cv2.aruco.generateImageMarker(dictionary, int(tag_id), n, borderBits=self.border_bits)
        return np.rot90(img < 128, 2)

    def rectangles(self):
        T, s = self.tag_size_mm, self.tag_spacing * self.tag_size_mm
        n = APRILTAG_FAMILIES[self.family][1] + 2 * self.border_bits
        cell = T / n
        rects = []
        corners = set()
        for t in range(self.n_tags):
            tr, tc = divmod(t, self.cols)
            x, y = tc * self._pitch, tr * self._pitch  # bottom-left, board frame
            top_left = self.to_pattern(np.array([x, y + T]))
            rects.extend(_bit_rectangles(self.tag_bits(self.first_id + t), top_left, cell))
            if self.symmetric_corners:
                for cx, cy in ((x - s, y - s), (x + T, y - s), (x + T, y + T), (x - s, y + T)):
                    corners.add((round(cx, 9), round(cy, 9)))
        for cx, cy in sorted(corners):
            px, py = self.to_pattern(np.array([cx, cy + s]))
            rects.append((px, py, s, s))
        return np.asarray(rects, dtype=np.float64)

    def corner_spacing_mm(self):
        return (
            min(self.tag_size_mm, self.tag_spacing * self.tag_size_mm)
            if self.tag_spacing > 0
            else self.tag_size_mm
        )


@dataclass(frozen=True, eq=False)
class CharucoBoard(Board):
    """OpenCV ChArUco board. Board frame as OpenCV's: origin at the board's top-left outer
    corner, x right, y down, z into the board; ids are OpenCV's ChArUco corner ids."""

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        b = cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_mm, self.marker_mm, d)
        b.setLegacyPattern(self.legacy_pattern)
        return b

    def to_pattern(self, xy):
        return np.asarray(xy, dtype=np.float64)[..., :2].copy()

    def rectangles(self):
        b = self.cv_board()
        d = b.getDictionary()
        markers = b.getObjPoints()  # each (4, 3): TL, TR, BR, BL
        ids = np.asarray(b.getIds()).ravel()
        s = self.square_mm
        white = set()
        rects = []
        n = d.markerSize + 2
        for corners, mid in zip(markers, ids):
            c = np.asarray(corners)[:, :2]
            centre = c.mean(axis=0)
            white.add((int(centre[0] // s), int(centre[1] // s)))
            bits = cv2.aruco.generateImageMarker(d, int(mid), n, borderBits=1) < 128
            rects.extend(_bit_rectangles(bits, c[0], self.marker_mm / n))
        for j in range(self.rows):
            for i in range(self.cols):
                if (i, j) not in white:
                    rects.append((i * s, j * s, s, s))
        return np.asarray(rects, dtype=np.float64)

    def corner_spacing_mm(self):
        return self.square_mm

    def subpix_extent_mm(self):
        # Markers sit (square - marker) / 2 from each corner, on both sides.
        return self.square_mm - self.marker_mm


@dataclass(frozen=True, eq=False)
class Chessboard(Board):
    """Chessboard. Board frame: origin at the first inner corner, x along a row of
    ``inner_corners[0]`` corners, y down the rows, z into the board; id = row * cols + col.
    The top-left square is black; with one odd and one even count the colours fix the
    orientation, so the corner order cannot flip by 180 degrees."""

    @property
    def inner_cols(self) -> int:
        return self.inner_corners[0]

    @property
    def inner_rows(self) -> int:
        return self.inner_corners[1]

    def to_pattern(self, xy):
        return np.asarray(xy, dtype=np.float64)[..., :2] + self.square_mm

    def rectangles(self):
        s = self.square_mm
        return np.asarray(
            [
                (i * s, j * s, s, s)
                for j in range(self.inner_rows + 1)
                for i in range(self.inner_cols + 1)
                if (i + j) % 2 == 0
            ],
            dtype=np.float64,
        )

    def corner_spacing_mm(self):
        return self.square_mm


@dataclass(frozen=True, eq=False)
class CircleGrid(Board):
    """Symmetric grid of black dots. Board frame: origin at the centre of the first dot, x
    along a row of ``dots[0]`` dots, y down the rows, z into the board; id = row * cols + col.

    The printed grid looks the same turned by 180 degrees (and by 90 when square), so which
    dot is first cannot be told from the print: the detector numbers the dots so that, in the
    image, x runs to the right and y down (see ``detect.py``). Two cameras that see the board
    the same way up (turned less than 45 degrees from each other about their optical axes)
    therefore number it alike."""

    @property
    def cols(self) -> int:
        return self.dots[0]

    @property
    def rows(self) -> int:
        return self.dots[1]

    def to_pattern(self, xy):
        return np.asarray(xy, dtype=np.float64)[..., :2] + self.diameter_mm / 2

    def rectangles(self):
        return np.zeros((0, 4))

    def circles(self):
        r = self.diameter_mm / 2
        centres = self.to_pattern(self.points[:, :2])
        return np.column_stack([centres, np.full(len(centres), r)])

    def corner_spacing_mm(self):
        return self.spacing_mm


def _bit_rectangles(
    bits: np.ndarray, top_left, cell: float
) -> list[tuple[float, float, float, float]]:
    """Black cells of a bit image as rectangles (horizontal runs merged), pattern mm."""
    x0, y0 = float(top_left[0]), float(top_left[1])
    out = []
    for r, row in enumerate(bits):
        c = 0
        while c < len(row):
            if row[c]:
                start = c
                while c < len(row) and row[c]:
                    c += 1
                out.append((x0 + start * cell, y0 + r * cell, (c - start) * cell, cell))
            else:
                c += 1
    return out


# --- loading -------------------------------------------------------------------------------
def resolve_board_path(name_or_path: str | Path) -> Path:
    """A board file path, or a name of a file in configs/boards/ (with or without .toml)."""
    p = Path(name_or_path)
    if p.exists():
        return p
    for cand in (BOARDS_DIR / p.name, BOARDS_DIR / f"{p.name}.toml"):
        if cand.exists():
            return cand
    known = ", ".join(sorted(f.stem for f in BOARDS_DIR.glob("*.toml"))) or "none"
    raise InputError(
        f"board file {name_or_path} not found (shipped boards in {BOARDS_DIR}: {known})"
    )


def load_board(name_or_path: str | Path) -> Board:
    """Read and validate a board TOML (keys: :class:`AprilGridSpec`, :class:`CharucoSpec`,
    :class:`ChessboardSpec`, :class:`CircleGridSpec`).

    Raises
    ------
    InputError
        File missing or unreadable.
    ConfigError
        Not UTF-8 TOML, or a key is missing, unknown or has a wrong value (names the file and
        the key).
    """
    path = resolve_board_path(name_or_path)
    _, d = read_toml(path)
    return board_from_dict(d, path)


def board_from_dict(d: dict[str, Any], path: str | Path = "<board>") -> Board:
    """Build a board from its TOML keys (ConfigError naming the key when invalid)."""
    spec = decode_table(d, BoardFile, path)
    if isinstance(spec, AprilGridSpec):
        return _aprilgrid(spec, d, path)
    if isinstance(spec, CharucoSpec):
        return _charuco(spec, d, path)
    if isinstance(spec, CircleGridSpec):
        return _circlegrid(spec, d, path)
    return _chessboard(spec, d, path)


def _aprilgrid(spec: AprilGridSpec, d, path) -> AprilGrid:
    if spec.symmetric_corners and spec.tag_spacing == 0:
        spec = replace(spec, symmetric_corners=False)  # no gap, no corner squares
    rows, cols, tag, spacing = spec.rows, spec.cols, spec.tag_size_mm, spec.tag_spacing
    name = spec.name or f"AprilGrid {cols}x{rows} {spec.family} {tag:g} mm"
    margin = max(10.0, tag / 2) if spec.margin_mm is None else spec.margin_mm
    pitch = tag * (1 + spacing)
    tr, tc = np.divmod(np.arange(rows * cols), cols)
    x0, y0 = tc * pitch, tr * pitch
    pts = np.zeros((4 * rows * cols, 3))
    o = spacing * tag if spec.symmetric_corners else 0.0
    size = (cols * pitch - spacing * tag + 2 * o, rows * pitch - spacing * tag + 2 * o)
    board = AprilGrid("aprilgrid", name, str(path), dict(d), pts, size, margin, spec)
    ids = board.tag_corner_ids(np.arange(rows * cols))
    for k, (dx, dy) in enumerate(((0, 0), (1, 0), (1, 1), (0, 1))):
        pts[ids[:, k], 0] = x0 + dx * tag
        pts[ids[:, k], 1] = y0 + dy * tag
    return board


def _charuco(spec: CharucoSpec, d, path) -> CharucoBoard:
    square = spec.square_mm
    name = spec.name or f"ChArUco {spec.cols}x{spec.rows} {square:g} mm {spec.dictionary}"
    margin = max(10.0, square / 2) if spec.margin_mm is None else spec.margin_mm
    size = (spec.cols * square, spec.rows * square)
    board = CharucoBoard("charuco", name, str(path), dict(d), np.zeros((0, 3)), size, margin, spec)
    object.__setattr__(
        board, "points", np.asarray(board.cv_board().getChessboardCorners(), dtype=np.float64)
    )
    return board


def _chessboard(spec: ChessboardSpec, d, path) -> Chessboard:
    (cols, rows), square = spec.inner_corners, spec.square_mm
    name = spec.name or f"Chessboard {cols}x{rows} inner corners {square:g} mm"
    margin = max(10.0, square) if spec.margin_mm is None else spec.margin_mm
    r, c = np.divmod(np.arange(cols * rows), cols)
    pts = np.column_stack([c * square, r * square, np.zeros(c.size)]).astype(np.float64)
    size = ((cols + 1) * square, (rows + 1) * square)
    return Chessboard("chessboard", name, str(path), dict(d), pts, size, margin, spec)


def _circlegrid(spec: CircleGridSpec, d, path) -> CircleGrid:
    (cols, rows), pitch, dia = spec.dots, spec.spacing_mm, spec.diameter_mm
    name = spec.name or f"Dot grid {cols}x{rows} {pitch:g} mm spacing {dia:g} mm dots"
    margin = max(10.0, pitch / 2) if spec.margin_mm is None else spec.margin_mm
    r, c = np.divmod(np.arange(cols * rows), cols)
    pts = np.column_stack([c * pitch, r * pitch, np.zeros(c.size)]).astype(np.float64)
    size = ((cols - 1) * pitch + dia, (rows - 1) * pitch + dia)
    return CircleGrid("circlegrid", name, str(path), dict(d), pts, size, margin, spec)

"""Calibration boards defined in TOML: AprilTag grids (Kalibr convention), ChArUco, chessboards.

A board knows its corner points in its own frame (mm, z = 0 on the board), numbered by a
board-frame id, and the black rectangles that draw it. Detectors report board ids, so a
corner can never be confused with another one between the two cameras.

Schema (documented in docs/calibration.md)::

    type = "aprilgrid"            # Kalibr AprilGrid
    family = "tag36h11"           # tag36h11 | tag36h10 | tag25h9 | tag16h5
    cols = 6                      # tags across (Kalibr tagCols)
    rows = 5                      # tags up (Kalibr tagRows)
    tag_size_mm = 30.0            # tag edge to edge, outer black border included
    tag_spacing = 0.3             # gap between tags as a ratio of tag_size_mm
    border_bits = 2               # black border width in bits (Kalibr prints 2)
    first_id = 0                  # id of the bottom-left tag (optional)
    symmetric_corners = true      # Kalibr's small squares at tag corners (optional)
    inverted = false              # printed white on black (optional)

    type = "charuco"              # OpenCV ChArUco
    cols = 7                      # squares across
    rows = 5                      # squares down
    square_mm = 30.0
    marker_mm = 22.0
    dictionary = "DICT_4X4_50"    # any cv2.aruco DICT_* name
    legacy_pattern = false        # pre-4.6 OpenCV / calib.io layout for even row counts
    inverted = false              # white markers on black squares (optional)

    type = "chessboard"
    inner_corners = [8, 5]        # [cols, rows] of inner corners: one odd, one even
    square_mm = 25.0

Every type also takes an optional ``name`` and ``margin_mm`` (white margin when printed).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np

from visemecap.errors import ConfigError, InputError
from visemecap.paths import CONFIGS

BOARDS_DIR = CONFIGS / "boards"

#: AprilTag families: OpenCV dictionary (used to draw them) and data bits per side.
APRILTAG_FAMILIES = {
    "tag36h11": (cv2.aruco.DICT_APRILTAG_36h11, 6),
    "tag36h10": (cv2.aruco.DICT_APRILTAG_36h10, 6),
    "tag25h9": (cv2.aruco.DICT_APRILTAG_25h9, 5),
    "tag16h5": (cv2.aruco.DICT_APRILTAG_16h5, 4),
}


@dataclass(frozen=True, eq=False)
class Board:
    """Common part of every board.

    Attributes
    ----------
    type : str
        ``"aprilgrid"``, ``"charuco"`` or ``"chessboard"``.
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
    inverted : bool
        Printed with black and white swapped inside the pattern (white markers on black
        squares); the margin stays white paper. AprilGrid and ChArUco only.
    """

    type: str
    name: str
    path: str | None
    definition: dict[str, Any]
    points: np.ndarray = field(repr=False)
    pattern_size_mm: tuple[float, float]
    margin_mm: float
    inverted: bool = False

    #: Sign of the board-frame z axis on the printed side: +1 if z points out of the print
    #: towards the viewer (Kalibr), -1 if into the board (OpenCV).
    front_z: ClassVar[int] = -1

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
    family: str = "tag36h11"
    rows: int = 0
    cols: int = 0
    tag_size_mm: float = 0.0
    tag_spacing: float = 0.0
    border_bits: int = 2
    first_id: int = 0
    symmetric_corners: bool = True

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

    rows: int = 0
    cols: int = 0
    square_mm: float = 0.0
    marker_mm: float = 0.0
    dictionary: str = "DICT_4X4_50"
    legacy_pattern: bool = False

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

    inner_cols: int = 0
    inner_rows: int = 0
    square_mm: float = 0.0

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
    """Read and validate a board TOML (see the module docstring for the schema).

    Raises
    ------
    InputError
        File missing or not TOML.
    ConfigError
        A key is missing or has a wrong value (names the file and the key).
    """
    path = resolve_board_path(name_or_path)
    try:
        with open(path, "rb") as f:
            d = tomllib.load(f)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a valid TOML board definition ({exc})") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, expected a board TOML file") from None
    return board_from_dict(d, path)


def board_from_dict(d: dict[str, Any], path: str | Path = "<board>") -> Board:
    """Build a board from its TOML keys (ConfigError naming the key when invalid)."""
    g = _Getter(d, path)
    kind = g.choice("type", ("aprilgrid", "charuco", "chessboard"))
    if kind == "aprilgrid":
        board = _aprilgrid(g, d, path)
    elif kind == "charuco":
        board = _charuco(g, d, path)
    else:
        board = _chessboard(g, d, path)
    unknown = set(d) - g.seen
    if unknown:
        raise ConfigError(path, sorted(unknown)[0], f"one of the {kind} keys {sorted(g.seen)}")
    return board


def _aprilgrid(g: _Getter, d, path) -> AprilGrid:
    family = g.choice("family", tuple(APRILTAG_FAMILIES), default="tag36h11")
    rows, cols = g.integer("rows", 1), g.integer("cols", 1)
    if rows * cols < 2:
        raise ConfigError(path, "rows", "rows * cols >= 2 tags", rows)
    tag = g.number("tag_size_mm", 0.0)
    spacing = g.number("tag_spacing", 0.0, default=0.3)
    if spacing > 1.0:
        raise ConfigError(
            path, "tag_spacing", "a ratio of the tag size between 0 and 1 (Kalibr: 0.3)", spacing
        )
    border = g.integer("border_bits", 1, default=2)
    first = g.integer("first_id", 0, default=0)
    n_codes = cv2.aruco.getPredefinedDictionary(APRILTAG_FAMILIES[family][0]).bytesList.shape[0]
    if first + rows * cols > n_codes:
        raise ConfigError(
            path,
            "rows",
            f"at most {n_codes - first} tags for {family} from id {first}",
            rows * cols,
        )
    symm = g.boolean("symmetric_corners", default=True)
    if symm and spacing == 0:
        symm = False
    name = g.string("name", default=f"AprilGrid {cols}x{rows} {family} {tag:g} mm")
    margin = g.number("margin_mm", 0.0, default=max(10.0, tag / 2))
    pitch = tag * (1 + spacing)
    tr, tc = np.divmod(np.arange(rows * cols), cols)
    x0, y0 = tc * pitch, tr * pitch
    n = 4 * rows * cols
    pts = np.zeros((n, 3))
    board = AprilGrid(
        "aprilgrid",
        name,
        str(path),
        dict(d),
        pts,
        (0.0, 0.0),
        margin,
        inverted=g.boolean("inverted", default=False),
        family=family,
        rows=rows,
        cols=cols,
        tag_size_mm=tag,
        tag_spacing=spacing,
        border_bits=border,
        first_id=first,
        symmetric_corners=symm,
    )
    ids = board.tag_corner_ids(np.arange(rows * cols))
    for k, (dx, dy) in enumerate(((0, 0), (1, 0), (1, 1), (0, 1))):
        pts[ids[:, k], 0] = x0 + dx * tag
        pts[ids[:, k], 1] = y0 + dy * tag
    o = spacing * tag if symm else 0.0
    size = (cols * pitch - spacing * tag + 2 * o, rows * pitch - spacing * tag + 2 * o)
    object.__setattr__(board, "pattern_size_mm", size)
    return board


def _charuco(g: _Getter, d, path) -> CharucoBoard:
    rows, cols = g.integer("rows", 2), g.integer("cols", 2)
    square = g.number("square_mm", 0.0)
    marker = g.number("marker_mm", 0.0)
    if marker >= square:
        raise ConfigError(path, "marker_mm", f"smaller than square_mm ({square})", marker)
    dict_names = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
    dictionary = g.choice("dictionary", tuple(dict_names), default="DICT_4X4_50")
    legacy = g.boolean("legacy_pattern", default=False)
    name = g.string("name", default=f"ChArUco {cols}x{rows} {square:g} mm {dictionary}")
    margin = g.number("margin_mm", 0.0, default=max(10.0, square / 2))
    n_markers = (rows * cols) // 2
    n_codes = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)).bytesList.shape[0]
    if n_markers > n_codes:
        raise ConfigError(
            path, "dictionary", f"a dictionary with at least {n_markers} markers", dictionary
        )
    board = CharucoBoard(
        "charuco",
        name,
        str(path),
        dict(d),
        np.zeros((0, 3)),
        (cols * square, rows * square),
        margin,
        inverted=g.boolean("inverted", default=False),
        rows=rows,
        cols=cols,
        square_mm=square,
        marker_mm=marker,
        dictionary=dictionary,
        legacy_pattern=legacy,
    )
    object.__setattr__(
        board, "points", np.asarray(board.cv_board().getChessboardCorners(), dtype=np.float64)
    )
    return board


def _chessboard(g: _Getter, d, path) -> Chessboard:
    ic = g.int_pair("inner_corners", 2)
    if (ic[0] + ic[1]) % 2 == 0:
        raise ConfigError(
            path,
            "inner_corners",
            "one odd and one even count (so the corner order cannot "
            "flip by 180 degrees between views or cameras)",
            list(ic),
        )
    square = g.number("square_mm", 0.0)
    name = g.string("name", default=f"Chessboard {ic[0]}x{ic[1]} inner corners {square:g} mm")
    margin = g.number("margin_mm", 0.0, default=max(10.0, square))
    r, c = np.divmod(np.arange(ic[0] * ic[1]), ic[0])
    pts = np.column_stack([c * square, r * square, np.zeros(c.size)]).astype(np.float64)
    return Chessboard(
        "chessboard",
        name,
        str(path),
        dict(d),
        pts,
        ((ic[0] + 1) * square, (ic[1] + 1) * square),
        margin,
        inner_cols=ic[0],
        inner_rows=ic[1],
        square_mm=square,
    )


class _Getter:
    """Typed access to TOML keys raising ConfigError(path, key, expected, got)."""

    _MISSING = object()

    def __init__(self, d: dict, path):
        self.d, self.path, self.seen = d, path, set()

    def _get(self, key, default):
        self.seen.add(key)
        if key in self.d:
            return self.d[key]
        if default is self._MISSING:
            raise ConfigError(self.path, key, "a value (key missing)")
        return default

    def choice(self, key, options, default=_MISSING):
        v = self._get(key, default)
        if v not in options:
            raise ConfigError(self.path, key, f"one of {', '.join(map(str, options))}", v)
        return v

    def integer(self, key, minimum, default=_MISSING):
        v = self._get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            raise ConfigError(self.path, key, f"an integer >= {minimum}", v)
        return v

    def number(self, key, above, default=_MISSING):
        v = self._get(key, default)
        if (
            isinstance(v, bool)
            or not isinstance(v, (int, float))
            or not np.isfinite(v)
            or v < above
            or (v == above and key != "tag_spacing" and key != "margin_mm")
        ):
            raise ConfigError(
                self.path,
                key,
                f"a number > {above}"
                if key not in ("tag_spacing", "margin_mm")
                else f"a number >= {above}",
                v,
            )
        return float(v)

    def boolean(self, key, default=_MISSING):
        v = self._get(key, default)
        if not isinstance(v, bool):
            raise ConfigError(self.path, key, "true or false", v)
        return v

    def string(self, key, default=_MISSING):
        v = self._get(key, default)
        if not isinstance(v, str):
            raise ConfigError(self.path, key, "a string", v)
        return v

    def int_pair(self, key, minimum):
        v = self._get(key, self._MISSING)
        if not (
            isinstance(v, list)
            and len(v) == 2
            and all(isinstance(x, int) and not isinstance(x, bool) and x >= minimum for x in v)
        ):
            raise ConfigError(self.path, key, f"[cols, rows], integers >= {minimum}", v)
        return int(v[0]), int(v[1])

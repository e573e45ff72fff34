"""Drawing boards: printable SVG/PDF at exact physical size, and raster textures for simulation.

Printable files are vector drawings in millimetres (SVG ``width="…mm"`` with a viewBox in mm;
PDF through matplotlib's PDF backend, 72 pt = 25.4 mm). A page holds the pattern with its
white margin, a 100 mm check ruler and the board's definition. With a paper size
(:func:`page_layout` ``paper=``) the board is placed at exact scale on that page, portrait or
landscape, the ruler and text below or beside the pattern, or :class:`InfeasibleError` says
the largest square or tag size that would fit. Print at 100 % ("actual size", no "fit to
page") and check the ruler.
"""

from __future__ import annotations

import io
import math
import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from visemecap.calibration.boards import Board, board_from_dict
from visemecap.errors import InfeasibleError, InputError

MM_PER_PT = 25.4 / 72.0
_TEXT_MM = 2.5  # height of the definition text
_LINE_MM = _TEXT_MM * 1.4
_CHAR_MM = 0.6 * _TEXT_MM  # average advance of the text font, for wrapping
RULER_MM = 100.0
_RULER_BAND_MM = 9.0  # ticks (3 mm), their labels and a gap
#: Paper sizes (width, height) in mm, portrait.
PAPERS = {"a4": (210.0, 297.0), "a3": (297.0, 420.0), "letter": (215.9, 279.4)}
#: Default unprintable border of a printer, mm (nothing is drawn there).
PRINTER_MARGIN_MM = 5.0


@dataclass
class PageLayout:
    """Where everything goes on the page, mm, origin top-left, y down.

    ``paper`` names the page (``"A4 landscape"``, ``"300 x 400 mm"``, ``"fitted"``);
    ``pattern_xy`` is the pattern's top-left corner. The info block (the ruler, then
    ``lines`` of text) is ``info_length`` mm long: from ``info_xy`` (its top-left corner)
    along x, or, when ``info_vertical``, from ``info_xy`` (its bottom-left corner) up the
    page, reading bottom to top."""

    width: float
    height: float
    paper: str
    pattern_xy: tuple[float, float]
    info_xy: tuple[float, float]
    info_length: float
    info_vertical: bool
    lines: list[str]


def parse_paper(text: str) -> tuple[str, tuple[float, float]]:
    """``a4``, ``a3``, ``letter`` or ``WxH`` / ``WxH_mm`` (mm) -> (label, (width, height) mm)."""
    t = text.strip().lower()
    if t in PAPERS:
        return ("Letter" if t == "letter" else t.upper()), PAPERS[t]
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*x\s*(\d+(?:\.\d+)?)(?:_?mm)?", t)
    if not m or min(float(m.group(1)), float(m.group(2))) <= 0:
        raise InputError(
            f"--paper {text!r}: expected a4, a3, letter or WIDTHxHEIGHT in mm (e.g. 300x400_mm)"
        )
    w, h = float(m.group(1)), float(m.group(2))
    return f"{w:g} x {h:g} mm", (w, h)


def _text_lines(board: Board) -> list[str]:
    pw, ph = board.pattern_size_mm
    return [
        f"visemecap calibration board: {board.name}",
        "; ".join(board.describe()),
        f"pattern {pw:.2f} x {ph:.2f} mm - print at 100 % (actual size, no fit to page) and "
        f"check the {RULER_MM:g} mm ruler before use",
    ]


def _wrap(lines: list[str], length_mm: float) -> list[str]:
    width = max(20, int(length_mm / _CHAR_MM))
    return [w for line in lines for w in textwrap.wrap(line, width)]


def _info_thickness(lines: list[str]) -> float:
    return _RULER_BAND_MM + len(lines) * _LINE_MM + 1.0


def page_layout(
    board: Board, paper: str | None = None, printer_margin_mm: float = PRINTER_MARGIN_MM
) -> PageLayout:
    """Lay the board out at exact scale.

    Without ``paper`` the page is fitted to the board: the pattern with ``margin_mm`` of white
    all round, the ruler and text below. With ``paper`` (see :func:`parse_paper`), the first
    of info-below/info-beside x portrait/landscape that fits: the pattern keeps its white
    margin (which may run into the printer's unprintable border: plain paper either way) and
    nothing is drawn within ``printer_margin_mm`` of the edge.

    Raises
    ------
    InfeasibleError
        The board does not fit the paper at exact scale; the message gives the largest
        ``square_mm`` / ``tag_size_mm`` that does.
    """
    lines = _text_lines(board)
    pm = float(printer_margin_mm)
    if paper is None:
        pw, ph = board.pattern_size_mm
        q = board.margin_mm
        w = max(pw + 2 * q, RULER_MM + 2 * pm)
        wrapped = _wrap(lines, w - 2 * pm)
        h = q + ph + q + _info_thickness(wrapped) + pm
        return PageLayout(
            w, h, "fitted", ((w - pw) / 2, q), (pm, q + ph + q), w - 2 * pm, False, wrapped
        )
    label, size = parse_paper(paper)
    found = _fit(board, label, size, pm)
    if found is None:
        raise InfeasibleError(_no_fit_message(board, label, size, pm))
    return found


def _fit(board: Board, label: str, size, pm: float) -> PageLayout | None:
    pw, ph = board.pattern_size_mm
    q = board.margin_mm
    lines = _text_lines(board)
    portrait = (min(size), max(size))
    eps = 1e-9
    for mode in ("below", "beside"):
        for W, H in (portrait, portrait[::-1]):
            name = (
                label
                if label.endswith(" mm")
                else f"{label} {'portrait' if W < H else 'landscape'}"
            )
            x0 = y0 = max(q, pm)
            if x0 + pw + max(q, pm) > W + eps or y0 + ph + max(q, pm) > H + eps:
                continue
            if mode == "below":
                top, length = y0 + ph + q, W - 2 * pm
                wrapped = _wrap(lines, length)
                if length >= RULER_MM and top + _info_thickness(wrapped) <= H - pm + eps:
                    return PageLayout(W, H, name, (x0, y0), (pm, top), length, False, wrapped)
            else:
                left, length = x0 + pw + q, H - 2 * pm
                wrapped = _wrap(lines, length)
                if length >= RULER_MM and left + _info_thickness(wrapped) <= W - pm + eps:
                    return PageLayout(W, H, name, (x0, y0), (left, H - pm), length, True, wrapped)
    return None


#: The board-file key that sets each board type's scale (others default to ``square_mm``), and
#: the key that scales with it.
_SIZE_KEYS = {"aprilgrid": "tag_size_mm", "circlegrid": "spacing_mm"}
_SCALED_WITH = {"charuco": "marker_mm", "circlegrid": "diameter_mm"}


def size_key(board: Board) -> str:
    """The board-file key that sets the board's scale: ``tag_size_mm``, ``spacing_mm`` or
    ``square_mm``."""
    return _SIZE_KEYS.get(board.type, "square_mm")


def resized(board: Board, value: float) -> Board:
    """The same board with its :func:`size_key` set to ``value`` mm (a ChArUco board's
    ``marker_mm`` and a dot grid's ``diameter_mm`` in proportion)."""
    d = dict(board.definition)
    key = size_key(board)
    if board.type in _SCALED_WITH:
        other = _SCALED_WITH[board.type]
        d[other] = float(d[other]) * value / float(d[key])
    d[key] = float(value)
    return board_from_dict(d, board.path or "<board>")


def largest_size_that_fits(board: Board, paper: str, printer_margin_mm=PRINTER_MARGIN_MM):
    """Largest :func:`size_key` value (mm, in 0.5 mm steps, at most the board's own) with
    which the board fits ``paper``, or None. Found by bisection over whole boards, since the
    default margin follows the size when the file does not set it."""
    label, size = parse_paper(paper)
    lo, hi, best = 1, int(math.floor(float(board.definition[size_key(board)]) * 2)), None
    while lo <= hi:
        mid = (lo + hi) // 2
        if _fit(resized(board, mid / 2), label, size, float(printer_margin_mm)) is not None:
            best, lo = mid / 2, mid + 1
        else:
            hi = mid - 1
    return best


def _no_fit_message(board: Board, label: str, size, pm: float) -> str:
    key = size_key(board)
    pw, ph = board.pattern_size_mm
    need = (
        f"{board.name} (pattern {pw:.1f} x {ph:.1f} mm with a {board.margin_mm:g} mm white "
        f"margin, the {RULER_MM:g} mm check ruler and its definition) does not fit on {label} "
        f"({size[0]:g} x {size[1]:g} mm, {pm:g} mm printer margin) at exact scale"
    )
    best = largest_size_that_fits(board, f"{size[0]}x{size[1]}", pm)
    if best is None:
        return need + "; use a larger paper (--paper a3 or WIDTHxHEIGHT_mm)"
    other = _SCALED_WITH.get(board.type)
    extra = f" and {other} = {getattr(resized(board, best), other):.2f}" if other else ""
    return (
        f"{need}; the largest {key} that fits is {best:g} mm{extra} (the file has "
        f"{board.definition[key]:g}): set it in a copy of the board file, or use a larger paper "
        "(--paper a3 or WIDTHxHEIGHT_mm)"
    )


def _ruler_rectangles() -> list[tuple[float, float, float, float]]:
    """The ruler as thin rectangles in info-block coordinates (along, across), mm: a 0.3 mm
    baseline and a tick every mm (1 mm long), 5 mm (2 mm) and 10 mm (3 mm), 0.2 mm wide and
    centred on the mark (so the block starts 0.1 mm before the 0 mark)."""
    rects = [(0.1, 3.0, RULER_MM, 0.3)]
    for k in range(int(RULER_MM) + 1):
        t = 3.0 if k % 10 == 0 else (2.0 if k % 5 == 0 else 1.0)
        rects.append((k, 3.0 - t, 0.2, t))
    return rects


def _info_items(layout: PageLayout):
    """(rectangles, texts) of the info block in page mm: rectangles ``(x, y, w, h)``, texts
    ``(x, y of the baseline, text, rotation deg counter-clockwise)``."""
    base = 3.3 + _TEXT_MM
    texts = [(0.0, base, "0"), (49.0, base, "50"), (98.0, base, f"{RULER_MM:g} mm")]
    texts += [(0.0, _RULER_BAND_MM + (i + 1) * _LINE_MM, t) for i, t in enumerate(layout.lines)]
    x0, y0 = layout.info_xy
    rects = _ruler_rectangles()
    if not layout.info_vertical:
        return (
            [(x0 + u, y0 + v, w, h) for u, v, w, h in rects],
            [(x0 + u, y0 + v, t, 0.0) for u, v, t in texts],
        )
    # Turned by 90 degrees: along = up the page from (x0, y0), across = to the right.
    return (
        [(x0 + v, y0 - u - w, h, w) for u, v, w, h in rects],
        [(x0 + v, y0 - u, t, 90.0) for u, v, t in texts],
    )


def _pattern_rectangles(board: Board, layout: PageLayout):
    """(black, white) rectangles of the pattern in page mm (white only for inverted boards,
    drawn over a black pattern area)."""
    x0, y0 = layout.pattern_xy
    rects = [(x0 + x, y0 + y, w, h) for x, y, w, h in board.rectangles()]
    if board.inverted:
        return [(x0, y0, *board.pattern_size_mm)], rects
    return rects, []


def _pattern_circles(board: Board, layout: PageLayout) -> np.ndarray:
    """(m, 3) black discs ``[x, y, radius]`` of the pattern in page mm."""
    c = np.array(board.circles(), dtype=np.float64).reshape(-1, 3)
    c[:, :2] += layout.pattern_xy
    return c


def to_svg(board: Board, layout: PageLayout | None = None) -> str:
    """The board as an SVG document whose user unit is the millimetre."""
    lay = layout or page_layout(board)
    w, h = lay.width, lay.height
    black, white = _pattern_rectangles(board, lay)
    ruler, texts = _info_items(lay)
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{w:.3f}mm" height="{h:.3f}mm" '
        f'viewBox="0 0 {w:.4f} {h:.4f}">',
        f'<rect x="0" y="0" width="{w:.4f}" height="{h:.4f}" fill="white"/>',
    ]
    for colour, rects in (("black", black + ruler), ("white", white)):
        out.append(f'<g fill="{colour}" shape-rendering="crispEdges">')
        out += [
            f'<rect x="{x:.4f}" y="{y:.4f}" width="{rw:.4f}" height="{rh:.4f}"/>'
            for x, y, rw, rh in rects
        ]
        out.append("</g>")
    discs = _pattern_circles(board, lay)
    if len(discs):
        out.append('<g fill="black">')
        out += [f'<circle cx="{x:.4f}" cy="{y:.4f}" r="{r:.4f}"/>' for x, y, r in discs]
        out.append("</g>")
    out.append(f'<g font-family="Helvetica, Arial, sans-serif" font-size="{_TEXT_MM}" fill="#333">')
    for x, y, t, rot in texts:
        turn = f' transform="rotate({-rot:g} {x:.3f} {y:.3f})"' if rot else ""
        out.append(f'<text x="{x:.3f}" y="{y:.3f}"{turn}>{_xml(t)}</text>')
    out.append("</g></svg>\n")
    return "\n".join(out)


def to_pdf(board: Board, layout: PageLayout | None = None) -> bytes:
    """The board as a one-page PDF of the layout's page size, drawn with matplotlib's PDF
    backend: rectangles as filled paths without outlines, text as embedded TrueType."""
    import matplotlib
    from matplotlib.backends.backend_pdf import FigureCanvasPdf
    from matplotlib.collections import PatchCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    lay = layout or page_layout(board)
    fig = Figure(figsize=(lay.width / 25.4, lay.height / 25.4))
    FigureCanvasPdf(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, lay.width)
    ax.set_ylim(lay.height, 0)  # mm, y down as on the page
    ax.set_axis_off()
    black, white = _pattern_rectangles(board, lay)
    ruler, texts = _info_items(lay)
    for colour, rects in (("black", black + ruler), ("white", white)):
        if rects:
            patches = [Rectangle((x, y), rw, rh) for x, y, rw, rh in rects]
            ax.add_collection(PatchCollection(patches, facecolor=colour, edgecolor="none", lw=0))
    discs = [Circle((x, y), r) for x, y, r in _pattern_circles(board, lay)]
    if discs:
        ax.add_collection(PatchCollection(discs, facecolor="black", edgecolor="none", lw=0))
    for x, y, t, rot in texts:
        ax.text(
            x,
            y,
            t,
            fontsize=_TEXT_MM / MM_PER_PT,
            color="#333333",
            rotation=rot,
            rotation_mode="anchor",
            ha="left",
            va="baseline",
        )
    buf = io.BytesIO()
    # TrueType text keeps the definition searchable; no padding keeps the page the figure.
    with matplotlib.rc_context({"pdf.fonttype": 42, "savefig.pad_inches": 0}):
        fig.savefig(buf, format="pdf", metadata={"Title": board.name, "Creator": "visemecap"})
    return buf.getvalue()


def write_board(
    board: Board,
    path: str | Path,
    paper: str | None = None,
    printer_margin_mm: float = PRINTER_MARGIN_MM,
) -> tuple[Path, PageLayout]:
    """Write ``board`` as SVG or PDF, chosen by the file extension, on ``paper`` (see
    :func:`page_layout`; nothing is written when it does not fit). Returns (path, layout)."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".svg", ".pdf"):
        raise InputError(
            f"{path}: unknown output format {ext or '(none)'}; use a .svg or .pdf file name"
        )
    layout = page_layout(board, paper, printer_margin_mm)
    if ext == ".svg":
        path.write_text(to_svg(board, layout), encoding="utf-8")
    else:
        path.write_bytes(to_pdf(board, layout))
    return path, layout


def rasterize(
    board: Board, px_per_mm: float, margin_mm: float | None = None
) -> tuple[np.ndarray, float]:
    """Board texture with exact area coverage at the black edges.

    Parameters
    ----------
    px_per_mm : float
        Texture resolution.
    margin_mm : float, optional
        White margin around the pattern (default: the board's ``margin_mm``).

    Returns
    -------
    texture : (H, W) float32
        Reflectance, 1 = white paper, 0 = black ink (inside the pattern of an inverted board
        the rectangles are paper and the rest ink). Pixel (i, j) covers pattern
        ``[(j, j+1) / px_per_mm - margin, …]`` (pixel centres at +0.5).
    margin_mm : float
        The margin used: pattern mm ``p`` is texture pixel ``(p + margin) * px_per_mm - 0.5``
        in OpenCV's pixel-centre convention.
    """
    m = board.margin_mm if margin_mm is None else float(margin_mm)
    W = int(np.ceil((board.pattern_size_mm[0] + 2 * m) * px_per_mm))
    H = int(np.ceil((board.pattern_size_mm[1] + 2 * m) * px_per_mm))
    ink = np.zeros((H, W), dtype=np.float64)
    for rect in board.rectangles():
        _add_coverage(ink, rect, m, px_per_mm)
    for disc in board.circles():
        _add_disc_coverage(ink, disc, m, px_per_mm)
    ink = np.clip(ink, 0.0, 1.0)
    if board.inverted:
        area = np.zeros_like(ink)
        _add_coverage(area, (0.0, 0.0, *board.pattern_size_mm), m, px_per_mm)
        ink = area - ink
    return (1.0 - np.clip(ink, 0.0, 1.0)).astype(np.float32), m


def _add_coverage(ink: np.ndarray, rect, margin_mm: float, px_per_mm: float) -> None:
    """Add the exact pixel coverage of one rectangle ``[x, y, w, h]`` (pattern mm) to ``ink``."""
    x, y, rw, rh = rect
    x0, x1 = (x + margin_mm) * px_per_mm, (x + rw + margin_mm) * px_per_mm
    y0, y1 = (y + margin_mm) * px_per_mm, (y + rh + margin_mm) * px_per_mm
    i0, i1 = int(np.floor(y0)), int(np.ceil(y1))
    j0, j1 = int(np.floor(x0)), int(np.ceil(x1))
    jj = np.arange(j0, j1)
    ii = np.arange(i0, i1)
    # Coverage of an axis-aligned rectangle is separable: overlap in x times overlap in y.
    ox = np.clip(np.minimum(x1, jj + 1) - np.maximum(x0, jj), 0, 1)
    oy = np.clip(np.minimum(y1, ii + 1) - np.maximum(y0, ii), 0, 1)
    ink[i0:i1, j0:j1] += oy[:, None] * ox[None, :]


def _add_disc_coverage(ink: np.ndarray, disc, margin_mm: float, px_per_mm: float) -> None:
    """Add the pixel coverage of one disc ``[x, y, radius]`` (pattern mm) to ``ink``, from 8 x 8
    samples per pixel on the disc's rim (exact inside and outside)."""
    cx, cy, r = (
        (disc[0] + margin_mm) * px_per_mm,
        (disc[1] + margin_mm) * px_per_mm,
        disc[2] * px_per_mm,
    )
    i0, i1 = max(int(np.floor(cy - r)), 0), min(int(np.ceil(cy + r)), ink.shape[0])
    j0, j1 = max(int(np.floor(cx - r)), 0), min(int(np.ceil(cx + r)), ink.shape[1])
    n = 8
    sub = (np.arange(n) + 0.5) / n
    y = (np.arange(i0, i1)[:, None] + sub[None]).ravel()
    x = (np.arange(j0, j1)[:, None] + sub[None]).ravel()
    inside = ((x[None, :] - cx) ** 2 + (y[:, None] - cy) ** 2) <= r * r
    cover = inside.reshape(i1 - i0, n, j1 - j0, n).mean(axis=(1, 3))
    ink[i0:i1, j0:j1] += cover


def _xml(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace('"', "&quot;")

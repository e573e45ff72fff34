"""Drawing boards: printable SVG/PDF at exact physical size, and raster textures for simulation.

Printable files are vector drawings in millimetres (SVG ``width="…mm"`` with a viewBox in mm;
PDF with the page size in points, 72 pt = 25.4 mm). Print them at 100 % ("actual size", no
"fit to page") and measure one square or tag to check.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from visemecap.calibration.boards import Board

MM_PER_PT = 25.4 / 72.0
_TEXT_MM = 3.0  # height of the definition text in the margin
_TEXT_BAND_MM = 6.0  # extra margin below the pattern per line of text


def page_layout(board: Board) -> tuple[float, float, float, float, list[str]]:
    """(page_width, page_height, pattern_x, pattern_y, text_lines), all mm.

    The pattern sits ``margin_mm`` from the left/top; the board definition is printed below it
    in the bottom margin."""
    lines = (
        [f"visemecap calibration board: {board.name}"]
        + board.describe()
        + [
            f"pattern {board.pattern_size_mm[0]:.2f} x {board.pattern_size_mm[1]:.2f} mm - print at 100 % "
            "(actual size) and measure before use"
        ]
    )
    m = board.margin_mm
    w = board.pattern_size_mm[0] + 2 * m
    text_h = len(lines) * _TEXT_MM * 1.4 + 2.0
    h = board.pattern_size_mm[1] + 2 * m + text_h
    return w, h, m, m, lines


def to_svg(board: Board) -> str:
    """The board as an SVG document whose user unit is the millimetre."""
    w, h, x0, y0, lines = page_layout(board)
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{w:.3f}mm" height="{h:.3f}mm" '
        f'viewBox="0 0 {w:.4f} {h:.4f}">',
        f'<rect x="0" y="0" width="{w:.4f}" height="{h:.4f}" fill="white"/>',
    ]
    if board.inverted:  # black pattern area, the rectangles in white paper
        pw, ph = board.pattern_size_mm
        out.append(
            f'<rect x="{x0:.4f}" y="{y0:.4f}" width="{pw:.4f}" height="{ph:.4f}" fill="black"/>'
        )
    out.append(f'<g fill="{"white" if board.inverted else "black"}" shape-rendering="crispEdges">')
    for x, y, rw, rh in board.rectangles():
        out.append(f'<rect x="{x0 + x:.4f}" y="{y0 + y:.4f}" width="{rw:.4f}" height="{rh:.4f}"/>')
    out.append("</g>")
    ty = y0 + board.pattern_size_mm[1] + board.margin_mm
    out.append(f'<g font-family="Helvetica, Arial, sans-serif" font-size="{_TEXT_MM}" fill="#333">')
    for i, line in enumerate(lines):
        out.append(
            f'<text x="{x0:.3f}" y="{ty + (i + 1) * _TEXT_MM * 1.4:.3f}">{_xml(line)}</text>'
        )
    out.append("</g></svg>\n")
    return "\n".join(out)


def to_pdf(board: Board) -> bytes:
    """The board as a one-page PDF (page size = board plus margins, in points)."""
    w, h, x0, y0, lines = page_layout(board)
    k = 1.0 / MM_PER_PT  # mm -> pt
    ops = ["1 1 1 rg", f"0 0 {w * k:.4f} {h * k:.4f} re f", "0 0 0 rg"]
    if board.inverted:
        pw, ph = board.pattern_size_mm
        ops += [f"{x0 * k:.4f} {(h - y0 - ph) * k:.4f} {pw * k:.4f} {ph * k:.4f} re f", "1 1 1 rg"]
    for x, y, rw, rh in board.rectangles():
        # PDF's origin is bottom-left with y up.
        ops.append(f"{(x0 + x) * k:.4f} {(h - y0 - y - rh) * k:.4f} {rw * k:.4f} {rh * k:.4f} re f")
    ty = y0 + board.pattern_size_mm[1] + board.margin_mm
    ops.append("0.2 0.2 0.2 rg")
    for i, line in enumerate(lines):
        yy = h - (ty + (i + 1) * _TEXT_MM * 1.4)
        ops.append(
            f"BT /F1 {_TEXT_MM * k:.3f} Tf {x0 * k:.4f} {yy * k:.4f} Td ({_pdf_text(line)}) Tj ET"
        )
    content = "\n".join(ops).encode("latin-1")
    objects = [
        b"<< /Type /Catalog /Pages 2 0 R >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        (
            f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {w * k:.4f} {h * k:.4f}] "
            f"/Resources << /Font << /F1 5 0 R >> >> /Contents 4 0 R >>"
        ).encode(),
        b"<< /Length %d >>\nstream\n" % len(content) + content + b"\nendstream",
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica >>",
    ]
    pdf = bytearray(b"%PDF-1.4\n")
    offsets = []
    for i, obj in enumerate(objects, start=1):
        offsets.append(len(pdf))
        pdf += b"%d 0 obj\n" % i + obj + b"\nendobj\n"
    xref = len(pdf)
    pdf += b"xref\n0 %d\n0000000000 65535 f \n" % (len(objects) + 1)
    for off in offsets:
        pdf += b"%010d 00000 n \n" % off
    pdf += b"trailer\n<< /Size %d /Root 1 0 R >>\nstartxref\n%d\n%%%%EOF\n" % (
        len(objects) + 1,
        xref,
    )
    return bytes(pdf)


def write_board(board: Board, path: str | Path) -> Path:
    """Write ``board`` as SVG or PDF, chosen by the file extension."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".svg":
        path.write_text(to_svg(board), encoding="utf-8")
    elif ext == ".pdf":
        path.write_bytes(to_pdf(board))
    else:
        from visemecap.errors import InputError

        raise InputError(
            f"{path}: unknown output format {ext or '(none)'}; use a .svg or .pdf file name"
        )
    return path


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


def _xml(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace('"', "&quot;")


def _pdf_text(s: str) -> str:
    s = s.encode("latin-1", "replace").decode("latin-1")
    return s.replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)")

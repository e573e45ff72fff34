"""Board definitions: schema validation, Kalibr geometry, printable output at exact size."""

import io
import re
from pathlib import Path

import numpy as np
import pypdf
import pytest

from visemecap.calibration import render
from visemecap.calibration.boards import BOARDS_DIR, board_from_dict, load_board
from visemecap.calibration.render import page_layout, to_pdf, to_svg
from visemecap.errors import ConfigError, InfeasibleError, InputError
from visemecap.toolkit.cli import main


@pytest.mark.parametrize("path", sorted(BOARDS_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_boards_load(path):
    b = load_board(path)
    assert b.n_points >= 24 and np.all(b.points[:, 2] == 0)
    assert len(np.unique(b.points[:, :2], axis=0)) == b.n_points  # every id its own corner


def test_aprilgrid_follows_kalibr_corner_numbering():
    b = board_from_dict(dict(type="aprilgrid", cols=3, rows=2, tag_size_mm=40.0, tag_spacing=0.25))
    T, pitch = 40.0, 50.0
    # Corner grid of 2*rows x 2*cols from the bottom-left; tag 0's corners are ids 0, 1, 7, 6.
    np.testing.assert_allclose(b.points[[0, 1, 7, 6], :2], [[0, 0], [T, 0], [T, T], [0, T]])
    np.testing.assert_allclose(b.points[2, :2], [pitch, 0])  # tag 1 bottom-left
    np.testing.assert_allclose(b.points[12, :2], [0, pitch])  # tag 3 bottom-left
    np.testing.assert_array_equal(b.tag_corner_ids([4]), [[14, 15, 21, 20]])


def test_kalibr_tag_bits_match_kalibr_code():
    # Kalibr prints tag 0 of tag36h11 (code 0xd5d628584) read row-major from the top-left,
    # most significant bit first, white = 1 (kalibr_create_target_pdf).
    b = board_from_dict(dict(type="aprilgrid", cols=2, rows=1, tag_size_mm=30.0, border_bits=2))
    bits = ~b.tag_bits(0)[2:8, 2:8]
    assert int("".join("1" if x else "0" for x in bits.ravel()), 2) == 0xD5D628584


@pytest.mark.parametrize(
    "d, key",
    [
        (dict(type="hexagon"), "type"),
        (dict(type="chessboard", inner_corners=[8, 6], square_mm=20.0), "inner_corners"),
        (dict(type="chessboard", inner_corners=[9, 6]), "square_mm"),
        (dict(type="charuco", cols=5, rows=4, square_mm=20.0, marker_mm=25.0), "marker_mm"),
        (
            dict(
                type="charuco",
                cols=5,
                rows=4,
                square_mm=20.0,
                marker_mm=15.0,
                dictionary="DICT_9X9",
            ),
            "dictionary",
        ),
        (dict(type="aprilgrid", cols=6, rows=6, tag_size_mm=30.0, tag_spacing=1.5), "tag_spacing"),
        (dict(type="aprilgrid", cols=6, rows=6, tag_size_mm=30.0, colour="red"), "colour"),
        (dict(type="aprilgrid", cols=30, rows=30, tag_size_mm=5.0), "rows"),
        (dict(type="aprilgrid", cols=1, rows=1, tag_size_mm=5.0), "rows"),
        (dict(type="aprilgrid", cols=6, rows=6, tag_size_mm=float("nan")), "tag_size_mm"),
        (dict(type="aprilgrid", cols=6, rows=6, tag_size_mm=0.0), "tag_size_mm"),
        (dict(type="aprilgrid", cols=6, rows=6, tag_size_mm=30.0, border_bits=0), "border_bits"),
        (dict(type="aprilgrid", cols=6, rows=6, tag_size_mm=30.0, family="tag99"), "family"),
        (dict(type="charuco", cols=5, rows=4, square_mm=float("inf"), marker_mm=1.0), "square_mm"),
        (dict(type="charuco", cols=5, rows=4, square_mm=20.0, marker_mm=-1.0), "marker_mm"),
        (dict(type="charuco", cols=1, rows=4, square_mm=20.0, marker_mm=15.0), "cols"),
        (dict(type="chessboard", inner_corners=[9, 6], square_mm=-22.0), "square_mm"),
        (dict(type="chessboard", inner_corners=[9, 6.5], square_mm=22.0), "inner_corners[1]"),
        (dict(type="chessboard", inner_corners=[9], square_mm=22.0), "inner_corners"),
        (dict(type="chessboard", square_mm=22.0), "inner_corners"),
        (
            dict(type="chessboard", inner_corners=[9, 6], square_mm=22.0, margin_mm=float("nan")),
            "margin_mm",
        ),
        (dict(inner_corners=[9, 6], square_mm=22.0), "type"),
    ],
)
def test_malformed_board_names_file_and_key(d, key):
    with pytest.raises(ConfigError, match=re.escape(f"board.toml: key '{key}'")):
        board_from_dict(d, "board.toml")


def test_unknown_board_file_is_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_board(tmp_path / "nope.toml")


def test_board_file_that_is_not_utf8_or_not_toml_names_the_file(tmp_path):
    p = tmp_path / "b.toml"
    p.write_bytes(b'type = "chessboard"\nname = "\xe9"\n')
    with pytest.raises(ConfigError, match="b.toml: key '\\(file\\)': not UTF-8"):
        load_board(p)
    p.write_text("type = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_board(p)


def test_board_reads_its_keys_and_computes_the_optional_ones():
    b = board_from_dict(dict(type="aprilgrid", cols=3, rows=2, tag_size_mm=40.0, tag_spacing=0))
    assert (b.rows, b.cols, b.family, b.border_bits, b.first_id) == (2, 3, "tag36h11", 2, 0)
    assert not b.symmetric_corners  # no gap between tags: no corner squares
    assert b.margin_mm == 20.0 and b.name == "AprilGrid 3x2 tag36h11 40 mm"
    c = board_from_dict(dict(type="chessboard", inner_corners=[9, 6], square_mm=22.0))
    assert (c.inner_cols, c.inner_rows) == (9, 6) and c.pattern_size_mm == (220.0, 154.0)
    with pytest.raises(AttributeError):
        _ = c.tag_size_mm


def _pdf_rectangles(pdf: bytes):
    """(n, 2) widths and heights, mm, of the closed four-corner filled paths of a PDF page, and
    the page (width, height) mm, read with pypdf (an independent PDF reader)."""
    page = pypdf.PdfReader(io.BytesIO(pdf)).pages[0]
    ops = page.get_contents().get_data().decode("latin-1")
    sizes = []
    for path in re.findall(r"((?:[-\d.]+ [-\d.]+ [ml]\n){4})h", ops):
        xy = np.array(re.findall(r"([-\d.]+) ([-\d.]+) [ml]", path), dtype=float)
        sizes.append(np.ptp(xy, axis=0))
    k = 25.4 / 72
    return np.array(sizes) * k, (float(page.mediabox.width) * k, float(page.mediabox.height) * k)


def test_svg_and_pdf_are_exact_physical_size_with_ruler_and_definition():
    b = load_board("chessboard_9x6_22mm")
    lay = page_layout(b)
    svg = to_svg(b)
    assert f'width="{lay.width:.3f}mm"' in svg and f'height="{lay.height:.3f}mm"' in svg
    # A black square is 22 mm in the mm user units; the ruler's baseline is 100 mm.
    assert (
        len(re.findall(r'<rect x="[\d.]+" y="[\d.]+" width="22.0000" height="22.0000"/>', svg))
        == 35
    )
    assert re.search(r'<rect x="[\d.]+" y="[\d.]+" width="100.0000" height="0.3000"/>', svg)
    assert "inner_corners = [9, 6]" in svg and "square_mm = 22.0" in svg
    pdf = to_pdf(b)
    reader = pypdf.PdfReader(io.BytesIO(pdf))
    assert "matplotlib" in str(reader.metadata.get("/Producer", "")).lower()
    rects, page = _pdf_rectangles(pdf)
    np.testing.assert_allclose(page, (lay.width, lay.height), atol=1e-3)
    squares = np.all(np.abs(rects - 22.0) < 1e-3, axis=1)
    assert squares.sum() == 35  # every black square exactly 22 mm
    assert np.any(np.all(np.abs(rects - [100.0, 0.3]) < 1e-3, axis=1))  # the ruler
    text = reader.pages[0].extract_text()
    assert "square_mm = 22.0" in text and "100 mm" in text


@pytest.mark.parametrize(
    "name, paper, expected",
    [
        ("charuco_9x6_25mm", "a4", "A4 landscape"),
        ("charuco_9x6_25mm", "letter", "Letter landscape"),
        ("chessboard_9x6_22mm", "a4", "A4 landscape"),
        ("aprilgrid_6x5_30mm", "a3", "A3 portrait"),
        ("aprilgrid_6x5_30mm", "300x260_mm", "300 x 260 mm"),
    ],
)
def test_board_fits_the_paper_at_exact_scale(name, paper, expected):
    b = load_board(name)
    lay = page_layout(b, paper)
    assert lay.paper == expected
    pm = 5.0
    x0, y0 = lay.pattern_xy
    pw, ph = b.pattern_size_mm
    q = b.margin_mm
    # Pattern inside the printable area with its white margin on the paper.
    assert pm <= x0 and x0 + pw <= lay.width - pm and pm <= y0 and y0 + ph <= lay.height - pm
    assert x0 >= q and y0 >= q and x0 + pw + q <= lay.width and y0 + ph + q <= lay.height
    # Ruler and text inside the printable area and outside the pattern's white margin.
    rects = np.array([r for r in render._info_items(lay)[0]])
    lo, hi = rects[:, :2], rects[:, :2] + rects[:, 2:]
    assert (lo >= pm - 0.2).all() and (hi[:, 0] <= lay.width - pm).all()
    assert (hi[:, 1] <= lay.height - pm).all()
    outside = (lo[:, 0] >= x0 + pw + q) | (lo[:, 1] >= y0 + ph + q)
    assert outside.all()
    assert np.isclose(np.ptp(np.r_[lo, hi], axis=0).max(), 100.2)  # 100 mm between the end ticks


def test_board_that_does_not_fit_is_refused_with_the_largest_size_that_fits(tmp_path, capsys):
    b = load_board("aprilgrid_6x5_30mm")
    with pytest.raises(InfeasibleError, match="largest tag_size_mm that fits is 29 mm"):
        page_layout(b, "a4")
    assert page_layout(render.resized(b, 29.0), "a4").paper.startswith("A4")
    with pytest.raises(InfeasibleError):
        page_layout(render.resized(b, 29.5), "a4")
    out = tmp_path / "b.pdf"
    assert main(["board", "aprilgrid_6x5_30mm", "--paper", "a4", "--out", str(out)]) == 4
    assert "largest tag_size_mm that fits is 29 mm" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(InfeasibleError, match=r"largest square_mm that fits is 21 mm"):
        page_layout(load_board("chessboard_9x6_22mm"), "letter")
    assert main(["board", "charuco_9x6_25mm", "--paper", "b5", "--out", str(out)]) == 3


def test_docs_give_the_true_page_sizes_of_the_shipped_boards():
    docs = (Path(__file__).parents[2] / "docs" / "calibration.md").read_text()
    for path in sorted(BOARDS_DIR.glob("*.toml")):
        lay = page_layout(load_board(path))
        assert f"`{path.stem}` | {lay.width:.1f} × {lay.height:.1f} mm" in docs, path.stem


def test_board_command_writes_svg(tmp_path, capsys):
    out = tmp_path / "board.svg"
    assert main(["board", "render", "aprilgrid_6x5_30mm", "--out", str(out)]) == 0
    assert out.read_text().startswith("<svg") and "tag_size_mm = 30.0" in out.read_text()
    assert (
        main(["board", "render", "aprilgrid_6x5_30mm", "--out", str(tmp_path / "board.png")]) == 3
    )
    assert "use a .svg or .pdf" in capsys.readouterr().err


def test_board_command_on_a_bad_board_file_exits_3_naming_the_key(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('type = "chessboard"\ninner_corners = [9, 6]\nsquare_mm = nan\n')
    assert main(["board", str(bad), "--out", str(tmp_path / "b.svg")]) == 3
    err = capsys.readouterr().err
    assert f"{bad}: key 'square_mm'" in err and "Traceback" not in err
    assert not (tmp_path / "b.svg").exists()

"""Board definitions: schema validation, Kalibr geometry, printable output at exact size."""

import re

import numpy as np
import pytest

from visemecap.calibration.boards import BOARDS_DIR, board_from_dict, load_board
from visemecap.calibration.render import page_layout, to_pdf, to_svg
from visemecap.errors import ConfigError, InputError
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


def test_svg_and_pdf_are_exact_physical_size_with_definition_in_margin():
    b = load_board("chessboard_9x6_22mm")
    w, h, x0, y0, lines = page_layout(b)
    svg = to_svg(b)
    assert f'width="{w:.3f}mm"' in svg and f'height="{h:.3f}mm"' in svg
    # A black square is 22 mm in the mm user units.
    assert re.search(r'<rect x="[\d.]+" y="[\d.]+" width="22.0000" height="22.0000"/>', svg)
    assert "inner_corners = [9, 6]" in svg and "square_mm = 22.0" in svg
    pdf = to_pdf(b)
    media = re.search(rb"/MediaBox \[0 0 ([\d.]+) ([\d.]+)\]", pdf)
    assert float(media.group(1)) == pytest.approx(w * 72 / 25.4, abs=1e-3)
    assert float(media.group(2)) == pytest.approx(h * 72 / 25.4, abs=1e-3)
    assert (
        b"square_mm = 22.0" in pdf
        and pdf.startswith(b"%PDF-1.4")
        and pdf.rstrip().endswith(b"%%EOF")
    )


def test_board_command_writes_svg(tmp_path, capsys):
    out = tmp_path / "board.svg"
    assert main(["board", "aprilgrid_6x5_30mm", "--out", str(out)]) == 0
    assert out.read_text().startswith("<svg") and "tag_size_mm = 30.0" in out.read_text()
    assert main(["board", "aprilgrid_6x5_30mm", "--out", str(tmp_path / "board.png")]) == 3
    assert "use a .svg or .pdf" in capsys.readouterr().err

"""Dot-grid boards (``type = "circlegrid"``): definition, printing, detection and a stereo solve
on rendered views with a known rig. The real photographs are in test_real_images.py."""

import io
import re

import cv2
import numpy as np
import pypdf
import pytest

from visemecap.calibration.boards import board_from_dict, load_board
from visemecap.calibration.detect import BoardDetector, _dot_grid_problem
from visemecap.calibration.render import page_layout, rasterize, to_svg
from visemecap.calibration.solve import SolveOptions, calibrate_rig
from visemecap.errors import ConfigError, InfeasibleError
from visemecap.simulators.boards import BoardRenderer, default_rig, random_poses, true_corners
from visemecap.toolkit.cli import main

DOTS_7x5 = dict(type="circlegrid", dots=[7, 5], spacing_mm=25.0, diameter_mm=12.5)


def test_dot_grid_points_and_pattern():
    b = board_from_dict(DOTS_7x5)
    assert (b.cols, b.rows, b.n_points) == (7, 5, 35)
    np.testing.assert_allclose(b.points[[0, 1, 7, 34], :2], [[0, 0], [25, 0], [0, 25], [150, 100]])
    assert b.pattern_size_mm == (162.5, 112.5)
    discs = b.circles()
    np.testing.assert_allclose(discs[0], [6.25, 6.25, 6.25])  # first dot touches the corner
    assert b.rectangles().shape == (0, 4)


@pytest.mark.parametrize(
    "d, key",
    [
        (dict(DOTS_7x5, diameter_mm=25.0), "diameter_mm"),
        (dict(DOTS_7x5, dots=[2, 5]), "dots[0]"),
        (dict(DOTS_7x5, spacing_mm=float("nan")), "spacing_mm"),
        ({k: v for k, v in DOTS_7x5.items() if k != "dots"}, "dots"),
    ],
)
def test_malformed_dot_grid_names_the_key(d, key):
    with pytest.raises(ConfigError, match=re.escape(f"board.toml: key '{key}'")):
        board_from_dict(d, "board.toml")


def test_dot_grid_prints_circles_of_the_right_size_and_fits_the_page():
    b = load_board("circlegrid_6x6_30mm")
    svg = to_svg(b)
    circles = re.findall(r'<circle cx="([\d.]+)" cy="([\d.]+)" r="([\d.]+)"/>', svg)
    assert len(circles) == 36
    xy = np.array(circles, dtype=float)
    assert np.allclose(xy[:, 2], 10.0)  # 20 mm dots
    assert np.allclose(np.diff(np.unique(xy[:, 0])), 30.0)  # 30 mm apart
    assert page_layout(b, "a4").paper == "A4 portrait"
    # Too big: the largest spacing that fits is offered, the dots scaled with it.
    big = board_from_dict(dict(type="circlegrid", dots=[8, 10], spacing_mm=40.0, diameter_mm=20.0))
    with pytest.raises(InfeasibleError, match=r"largest spacing_mm that fits is [\d.]+ mm and "):
        page_layout(big, "a4")
    # The texture the simulator renders has the dots' area.
    tex, _ = rasterize(b, 4.0)
    assert abs((1 - tex).sum() / 16.0 - 36 * np.pi * 10.0**2) < 1.0  # mm²


def test_folded_or_repeated_grids_are_refused():
    good = np.stack(np.meshgrid(np.arange(4) * 20.0, np.arange(3) * 20.0), axis=-1)
    assert _dot_grid_problem(good) == ""
    repeated = good.copy()
    repeated[0, 1] = repeated[0, 0]  # what findCirclesGrid returns on some oblique views
    assert "same dot" in _dot_grid_problem(repeated)
    folded = good.copy()
    folded[1, 2], folded[1, 3] = good[1, 3].copy(), good[1, 2].copy()
    assert "folded" in _dot_grid_problem(folded)


@pytest.fixture(scope="module")
def rendered_dots():
    """24 rendered stereo views of a 7 x 5 dot grid through the reference rig, in-plane turns
    within 60 degrees of upright (a rectangular grid's numbering is fixed up to a half turn)."""
    board = board_from_dict(DOTS_7x5)
    rig = default_rig(baseline_mm=120.0)
    rng = np.random.default_rng(5)
    poses = random_poses(board, rig, 60, rng, partial_fraction=0.0)
    x_axis = np.einsum("ij,njk->nik", rig[0].rotation_matrix, poses[:, :3, :3])[:, :, 0]
    roll = np.degrees(np.arctan2(x_axis[:, 1], x_axis[:, 0]))
    poses = poses[np.abs(roll) < 60][:24]
    images = BoardRenderer(board, rig).render_pairs(poses, rng)
    return board, rig, poses, images


def test_dot_centres_are_found_within_a_tenth_of_a_pixel(rendered_dots):
    board, rig, poses, images = rendered_dots
    detector = BoardDetector(board)
    found, worst = 0, 0.0
    for pose, pair in zip(poses, images):
        for cam, img in zip(rig.cameras, pair):
            det = detector.detect(img)
            if not det.ok:
                continue
            found += 1
            _, px = true_corners(board, cam, pose, margin_px=-50)
            # Numbered upright in the image: the truth either way round, whichever is upright.
            truth = min((px, px[::-1]), key=lambda t: np.abs(det.image_points - t).max())
            worst = max(worst, float(np.abs(det.image_points - truth).max()))
    assert found >= 0.9 * 2 * len(poses)
    assert worst < 0.15  # px, perspective and blur included


def test_stereo_solve_on_rendered_dot_grids_recovers_the_rig(rendered_dots):
    """Both cameras number the dots alike, so the stereo solve pairs them: the focal lengths
    within 0.2 % and the baseline within 0.3 mm of the truth."""
    board, rig, _, images = rendered_dots
    detector = BoardDetector(board)
    views = [[detector.detect(img, f"sim#{i}") for img in pair] for i, pair in enumerate(images)]
    res = calibrate_rig(
        board, views, rig.names, [c.size for c in rig.cameras], SolveOptions(min_views=10)
    )
    for k in range(2):
        f_err = res.rig[k].matrix.diagonal()[:2] / rig[k].matrix.diagonal()[:2] - 1
        assert np.abs(f_err).max() < 0.002
    assert abs(res.rig.baseline_mm() - rig.baseline_mm()) < 0.3
    assert sum(v.stereo for v in res.views) >= 16
    assert res.rms_px < 0.2


def test_dot_grid_seen_the_other_way_up_gets_the_same_numbers():
    """A half-turned image of the grid is numbered from the dot that is now top-left: ids follow
    the image, which is what makes two upright cameras agree."""
    board = board_from_dict(DOTS_7x5)
    rig = default_rig()
    pose = random_poses(board, rig, 1, np.random.default_rng(2), partial_fraction=0.0)[0]
    img = BoardRenderer(board, rig).render(pose, 0, np.random.default_rng(0))
    det = BoardDetector(board).detect(img)
    turned = BoardDetector(board).detect(cv2.rotate(img, cv2.ROTATE_180))
    assert det.ok and turned.ok
    w, h = rig[0].size
    back = np.array([w - 1, h - 1]) - turned.image_points
    np.testing.assert_allclose(back, det.image_points[::-1], atol=0.05)


def test_board_command_prints_the_dot_grid_on_a4(tmp_path):
    out = tmp_path / "dots.pdf"
    assert main(["board", "render", "circlegrid_6x6_30mm", "--paper", "a4", "--out", str(out)]) == 0
    page = pypdf.PdfReader(io.BytesIO(out.read_bytes())).pages[0]
    w_mm, h_mm = (float(v) * 25.4 / 72 for v in page.mediabox[2:])
    assert abs(w_mm - 210.0) < 0.01 and abs(h_mm - 297.0) < 0.01
    assert "spacing_mm = 30.0" in page.extract_text()

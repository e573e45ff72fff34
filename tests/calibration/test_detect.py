"""Detection: every tag of a clean board, partial views, fixed corner order, failure reasons."""

import cv2
import numpy as np
import pytest

from visemecap.calibration.boards import board_from_dict, load_board
from visemecap.calibration.detect import BoardDetector
from visemecap.calibration.render import rasterize
from visemecap.simulators.boards import BoardRenderer, RenderSettings, random_poses, true_corners

QUICK = RenderSettings(supersample=2, texture_px_per_mm=6.0)


def _grid_6x5(border_bits: int, symmetric_corners: bool):
    """A 6x5 AprilGrid of 30 mm tags, 9 mm apart."""
    return board_from_dict(
        dict(
            type="aprilgrid",
            cols=6,
            rows=5,
            tag_size_mm=30.0,
            tag_spacing=0.3,
            border_bits=border_bits,
            symmetric_corners=symmetric_corners,
        )
    )


def _errors(det, ids, px):
    lut = dict(zip(ids.tolist(), px))
    assert set(det.ids.tolist()) <= set(lut), "detected a corner the truth says is not in view"
    return np.array([det.image_points[j] - lut[i] for j, i in enumerate(det.ids.tolist())])


@pytest.mark.parametrize("border_bits", [1, 2])
def test_apriltag_detector_finds_every_tag_of_a_clean_rendered_board(border_bits):
    b = _grid_6x5(border_bits, symmetric_corners=False)
    ppm = 2.0
    tex, margin = rasterize(b, ppm)
    det = BoardDetector(b).detect((tex * 255).astype(np.uint8))
    assert det.ok and det.n_corners == b.n_points  # all 30 tags, 4 corners each
    truth = (b.to_pattern(b.points[det.ids, :2]) + margin) * ppm - 0.5
    assert np.abs(det.image_points - truth).max() < 0.3


def test_kalibr_grid_with_corner_squares_is_detected_and_refined():
    b = board_from_dict(
        dict(type="aprilgrid", cols=6, rows=5, tag_size_mm=30.0, tag_spacing=0.3, border_bits=2)
    )
    assert b.symmetric_corners
    tex, margin = rasterize(b, 2.0)
    det = BoardDetector(b).detect(cv2.GaussianBlur((tex * 255).astype(np.uint8), (0, 0), 0.8))
    assert det.n_corners == b.n_points
    truth = (b.to_pattern(b.points[det.ids, :2]) + margin) * 2.0 - 0.5
    assert np.sqrt(np.mean(np.sum((det.image_points - truth) ** 2, axis=1))) < 0.1


def test_rendered_views_match_truth_including_partial_views(
    aprilgrid, truth_rig, rendered_aprilgrid
):
    poses, images = rendered_aprilgrid
    det = BoardDetector(aprilgrid)
    all_err, partial_seen = [], 0
    for pose, pair in zip(poses, images):
        for cam, img in zip(truth_rig.cameras, pair):
            ids, px = true_corners(aprilgrid, cam, pose, margin_px=-20)
            d = det.detect(img)
            if d.ok:
                all_err.append(_errors(d, ids, px))
                partial_seen += (
                    d.n_corners < aprilgrid.n_points and cam.in_image(px).sum() < aprilgrid.n_points
                )
    d = np.linalg.norm(np.concatenate(all_err), axis=1)
    # The apriltag package's corners: ~0.2 px RMS, rare outliers up to ~2 px on oblique tags.
    assert np.sqrt(np.mean(d**2)) < 0.3 and np.percentile(d, 99) < 1.0 and d.max() < 3.0
    assert partial_seen >= 2  # views with part of the board outside the image were used


@pytest.mark.parametrize("name", ["charuco_9x6_25mm", "chessboard_9x6_22mm"])
def test_corner_order_follows_board_ids_when_the_board_is_turned_over(name, truth_rig):
    """Same board turned by 180 degrees in its plane: ids still land on the right corners."""
    b = load_board(name)
    r = BoardRenderer(b, truth_rig, QUICK)
    det = BoardDetector(b)
    base = np.eye(3) if b.front_z < 0 else np.diag([1.0, -1.0, -1.0])
    for angle in (0.0, np.pi):
        R = cv2.Rodrigues(np.array([0.2, -0.15, angle]))[0] @ base
        pose = np.eye(4)
        pose[:3, :3] = R
        pose[:3, 3] = np.array([60.0, 0.0, 460.0]) - R @ b.points.mean(
            axis=0
        )  # between the cameras
        for k, cam in enumerate(truth_rig.cameras):
            d = det.detect(r.render(pose, k, np.random.default_rng(0)))
            ids, px = true_corners(b, cam, pose)
            assert d.ok and d.n_corners == b.n_points, d.reason
            assert np.abs(_errors(d, ids, px)).max() < 0.5


def test_chessboard_partial_view_fails_with_a_reason(truth_rig):
    b = load_board("chessboard_9x6_22mm")
    pose = np.eye(4)
    pose[:3, 3] = [-200.0, -60.0, 400.0]  # most of the board off the left edge
    d = BoardDetector(b).detect(BoardRenderer(b, truth_rig, QUICK).render(pose, 0))
    assert not d.ok and "every inner corner must be in view" in d.reason


def test_blank_and_foreign_images_give_reasons(aprilgrid):
    blank = np.full((384, 512), 128, np.uint8)
    assert "no tag36h11 tags found" in BoardDetector(aprilgrid).detect(blank).reason
    assert (
        "no DICT_4X4_50 markers found"
        in BoardDetector(load_board("charuco_9x6_25mm")).detect(blank).reason
    )
    # A grid whose tags have other ids than the definition says: named as a definition problem.
    other = board_from_dict(
        dict(
            type="aprilgrid",
            cols=3,
            rows=2,
            tag_size_mm=30.0,
            first_id=100,
            symmetric_corners=False,
        )
    )
    tex, _ = rasterize(other, 2.0)
    d = BoardDetector(aprilgrid).detect((tex * 255).astype(np.uint8))
    assert not d.ok and "not on this board" in d.reason and "check rows, cols, first_id" in d.reason


def test_charuco_partial_view_keeps_the_visible_corners_with_their_ids(truth_rig):
    b = load_board("charuco_9x6_25mm")
    R = cv2.Rodrigues(np.array([0.1, 0.2, 0.3]))[0]
    pose = np.eye(4)
    pose[:3, :3] = R
    pose[:3, 3] = np.array([-230.0, 0.0, 420.0]) - R @ b.points.mean(
        axis=0
    )  # left part off the image
    ids, px = true_corners(b, truth_rig.cameras[0], pose)
    assert 10 < ids.size < b.n_points
    d = BoardDetector(b).detect(BoardRenderer(b, truth_rig, QUICK).render(pose, 0))
    assert d.ok and d.n_corners >= 0.6 * ids.size
    assert np.abs(_errors(d, ids, px)).max() < 0.5


def test_kalibr_grid_with_corner_squares_is_detected_as_well_as_without(truth_rig):
    """The same poses rendered with and without Kalibr's corner squares: as many corners
    found (within 5 %) and as accurate."""
    stats = {}
    for symmetric in (False, True):
        b = _grid_6x5(2, symmetric_corners=symmetric)
        rng = np.random.default_rng(5)
        poses = random_poses(b, truth_rig, 12, rng)
        renderer = BoardRenderer(b, truth_rig, QUICK)
        det, found, total, err = BoardDetector(b), 0, 0, []
        for pose in poses:
            ids, px = true_corners(b, truth_rig.cameras[0], pose, margin_px=3)
            d = det.detect(renderer.render(pose, 0, rng))
            total += ids.size
            lut = dict(zip(ids.tolist(), px))
            hits = [j for j, i in enumerate(d.ids.tolist()) if i in lut]
            found += len(hits)
            err += [np.linalg.norm(d.image_points[j] - lut[d.ids[j]]) for j in hits]
        err = np.asarray(err)
        stats[symmetric] = (found / total, np.sqrt(np.mean(err**2)), np.percentile(err, 99))
    (f0, rms0, p0), (f1, rms1, p1) = stats[False], stats[True]
    assert f0 > 0.85 and f1 >= f0 - 0.05
    assert rms1 <= max(1.2 * rms0, 0.25) and p1 <= max(1.2 * p0, 0.5)

"""Bright-dot detection: sub-pixel accuracy against dots drawn at known positions, rejection of
blobs that are not markers."""

import cv2
import numpy as np

from visemecap.rig.tracking.detect import DetectParams, detect_markers

H, W = 384, 512


def draw_dots(xy, rng, sigma=1.3, peak=170.0, background=20.0, noise=2.0, oversample=8):
    """Gaussian spots integrated over each pixel by supersampling (independent of the
    simulator's erf-based renderer), plus Gaussian read noise, quantised to uint8."""
    img = np.full((H, W), background)
    r = 7
    sub = (np.arange(oversample) + 0.5) / oversample - 0.5
    for x, y in xy:
        xi, yi = int(round(x)), int(round(y))
        px = np.arange(xi - r, xi + r + 1)[:, None] + sub[None, :]
        py = np.arange(yi - r, yi + r + 1)[:, None] + sub[None, :]
        gx = np.exp(-0.5 * ((px - x) / sigma) ** 2).mean(axis=1)
        gy = np.exp(-0.5 * ((py - y) / sigma) ** 2).mean(axis=1)
        img[yi - r : yi + r + 1, xi - r : xi + r + 1] += peak * np.outer(gy, gx)
    img += rng.normal(0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def grid_positions(rng, n_x=6, n_y=5):
    gx, gy = np.meshgrid(np.linspace(40, W - 40, n_x), np.linspace(40, H - 40, n_y))
    return np.c_[gx.ravel(), gy.ravel()] + rng.uniform(-0.5, 0.5, (n_x * n_y, 2))


def nearest_errors(found, truth):
    d = np.linalg.norm(truth[:, None] - found[None], axis=2)
    return d.min(axis=1)


def test_intensity_weighted_centroids_are_subpixel_accurate_and_beat_binary_centroids():
    rng = np.random.default_rng(0)
    errs, binary_errs = [], []
    for _ in range(6):
        xy = grid_positions(rng)
        img = draw_dots(xy, rng)
        det = detect_markers(img)
        assert len(det.xy) == len(xy)
        errs.append(nearest_errors(det.xy, xy))
        # the binary centroid of the same blobs, for comparison
        _, b = cv2.threshold(img, int(det.threshold), 255, cv2.THRESH_BINARY)
        n, _, _, cents = cv2.connectedComponentsWithStats(b)
        binary_errs.append(nearest_errors(cents[1:], xy))
    rmse = np.sqrt(np.mean(np.square(errs)))
    rmse_binary = np.sqrt(np.mean(np.square(binary_errs)))
    assert rmse < 0.05, rmse
    assert rmse < rmse_binary / 2, (rmse, rmse_binary)


def test_pixel_centres_are_on_integers():
    rng = np.random.default_rng(1)
    xy = np.array([[100.0, 200.0], [300.25, 120.75]])
    det = detect_markers(draw_dots(xy, rng, noise=0.0))
    order = np.argsort(det.xy[:, 0])
    np.testing.assert_allclose(det.xy[order], xy, atol=0.02)


def test_rejects_specks_big_blobs_and_elongated_blobs():
    rng = np.random.default_rng(2)
    img = draw_dots(np.array([[250.3, 190.6]]), rng)
    img[50, 50] = 200  # a hot pixel: too small
    cv2.circle(img, (420, 80), 16, 200, -1)  # a reflection: too big
    cv2.ellipse(img, (120, 300), (12, 2), 30, 0, 360, 200, -1)  # a streak: not round
    det = detect_markers(img, DetectParams(min_area=3, max_area=200))
    assert len(det.xy) == 1
    np.testing.assert_allclose(det.xy[0], [250.3, 190.6], atol=0.1)
    assert det.n_rejected == 3


def test_excluded_rectangle_hides_the_led_and_threshold_follows_the_background():
    rng = np.random.default_rng(3)
    xy = np.array([[100.4, 100.2], [15.0, 370.0]])
    img = draw_dots(xy, rng, background=70.0)
    det = detect_markers(img, DetectParams(exclude=[(5, 360, 20, 20)]))
    assert len(det.xy) == 1 and abs(det.xy[0, 0] - 100.4) < 0.1
    assert 80 < det.threshold < 130  # above the raised background, below the dots


def test_empty_frame_gives_no_detections():
    det = detect_markers(np.full((H, W), 10, np.uint8))
    assert det.xy.shape == (0, 2) and det.n_rejected == 0


def test_a_dot_cut_by_the_image_border_is_rejected_not_misplaced():
    """Half a dot at the border would give a centroid pulled inwards by ~1 px."""
    img = np.full((60, 80), 10, np.uint8)
    yy, xx = np.mgrid[0:60, 0:80]
    for cx, cy in ((40.3, 30.2), (0.6, 20.0), (50.0, 59.4)):
        img += (180 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 1.5**2))).astype(np.uint8)
    det = detect_markers(img)
    np.testing.assert_allclose(det.xy, [[40.3, 30.2]], atol=0.05)
    assert det.n_rejected == 2
    # the same through a search rectangle that reaches the border: still rejected; one
    # inside the image (not at its border) cuts nothing off a dot it contains
    assert len(detect_markers(img, roi=(0, 0, 60, 60)).xy) == 1
    np.testing.assert_allclose(
        detect_markers(img, roi=(30, 20, 20, 20)).xy, [[40.3, 30.2]], atol=0.05
    )

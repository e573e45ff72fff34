"""Tracking a real camera sequence: ViSP's ``mire-2`` (Debian ``visp-images-data``).

501 frames of a hand-held black target with four white dots (and a large central one)
filmed in front of a cluttered scene: motion, perspective (dots become ellipses), real noise.
The frames become a lossless ``file:`` video; ``rig layout --template generic`` names the
dots, the capture worker tracks them as in ``rig record``. The reference is independent of
the tracker: OpenCV's SimpleBlobDetector in every frame, the four small blobs around the large
one, each dot's identity given by its quadrant about the large dot's centre.

Tolerances: every frame has all four dots tracked, and in every frame the reference finds
(at least 95 %) each track is nearest to the reference dot of its own quadrant (identity);
the track and SimpleBlobDetector centres agree within 0.25 px in 99 % of the dot-frames and
within 0.5 px in all (SimpleBlobDetector averages binary centroids over a ladder of
thresholds, the tracker weights by intensity above one threshold: on oblique, blurred dots
the two legitimately differ by about a tenth of a pixel; measured 0.03 px median, 0.10 px
99th percentile, 0.15 px max).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.rig.dots_video import write_video
from visemecap.rig.cli import main as rig_main
from visemecap.rig.ring import CapturedFrame, CaptureWorker
from visemecap.rig.tracking.marker_layout import load_layout

MIRE = Path("/usr/share/visp-images-data/ViSP-images/mire-2")


@pytest.fixture(scope="module")
def mire_video(tmp_path_factory):
    files = sorted(MIRE.glob("image.*.pgm"))
    if len(files) < 500:
        reason = f"{MIRE} not found (apt-get install visp-images-data)"
        if os.environ.get("CI"):
            pytest.fail(f"CI is set and {reason}")
        pytest.skip(reason)
    frames = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
    path = tmp_path_factory.mktemp("mire") / "mire.mkv"
    write_video(path, frames, 30.0)
    return path, frames


def _blob_detector(min_area, max_area, min_circularity, min_inertia):
    p = cv2.SimpleBlobDetector_Params()
    p.filterByColor, p.blobColor = True, 255
    p.filterByArea, p.minArea, p.maxArea = True, min_area, max_area
    p.filterByCircularity, p.minCircularity = True, min_circularity
    p.filterByConvexity, p.minConvexity = True, 0.9
    p.filterByInertia, p.minInertiaRatio = True, min_inertia
    p.minThreshold, p.maxThreshold, p.thresholdStep = 100, 240, 10
    return cv2.SimpleBlobDetector_create(p)


def _surround(im, xy, size) -> float:
    """Fraction of the ring 0.6-0.9 blob diameters around ``xy`` (just outside the blob) darker
    than grey 128 (the dots are saturated white, the target black to dark grey)."""
    r_out = int(np.ceil(0.9 * size)) + 1
    x0, y0 = max(int(xy[0]) - r_out, 0), max(int(xy[1]) - r_out, 0)
    win = im[y0 : int(xy[1]) + r_out + 1, x0 : int(xy[0]) + r_out + 1]
    yy, xx = np.mgrid[0 : win.shape[0], 0 : win.shape[1]]
    r = np.hypot(xx + x0 - xy[0], yy + y0 - xy[1])
    ring = (r >= 0.6 * size) & (r <= 0.9 * size)
    return float(np.mean(win[ring] < 128)) if ring.any() else 0.0


def reference_dots(frames):
    """Per frame ``(4, 2)`` dot centres ordered by quadrant about the large dot (upper left,
    upper right, lower left, lower right): in each quadrant the small blob on a mostly
    black surround (the target; clutter blobs sit on bright backgrounds) nearest the large dot
    within 4.6 of its radii (the dots sit at 2.7-3.9 radii); None when SimpleBlobDetector
    misses the large dot or a quadrant."""
    # small dots: any convex ellipse (seen obliquely); the large dot: the roundest big blob
    small, big = _blob_detector(40, 400, 0.3, 0.05), _blob_detector(600, 8000, 0.5, 0.1)
    out = []
    for im in frames:
        b = big.detect(im)
        if not b:
            out.append(None)
            continue
        c = max(b, key=lambda k: k.size)
        centre, radius = np.array(c.pt), c.size / 2
        kps = [k for k in small.detect(im) if _surround(im, k.pt, k.size) >= 0.5]
        pts = np.array([k.pt for k in kps]).reshape(-1, 2)
        dist = np.linalg.norm(pts - centre, axis=1)
        quadrant = (pts[:, 0] > centre[0]).astype(int) + 2 * (pts[:, 1] > centre[1])
        dots = []
        for q in range(4):
            near = np.nonzero((quadrant == q) & (dist < 4.6 * radius))[0]
            if len(near):
                dots.append(pts[near[np.argmin(dist[near])]])
        out.append(np.array(dots) if len(dots) == 4 else None)
    return out


def test_real_dot_target_tracked_with_identity_on_every_frame(mire_video, tmp_path):
    path, frames = mire_video
    cfg = tmp_path / "rig.toml"
    cfg.write_text(f'[[cameras]]\nname = "cam"\nuri = "file:{path}?pace=fast"\n')
    # what an operator does on this scene: the automatic threshold is defeated by the
    # bright clutter (rig layout says so), the dots are seen obliquely, and only the
    # target's dots are to be named
    args = [
        "layout",
        "--config",
        str(cfg),
        "--template",
        "generic",
        "--threshold",
        "150",
        "--min-inertia",
        "0.05",
        "--min-area",
        "20",
        "--roi",
        "70,155,185,118",
        "--led",
        "none",
        "--expect",
        "4",
        "--seconds",
        "0.1",
        "--out",
        str(tmp_path / "lay"),
    ]
    assert rig_main(args) == 0
    layout = load_layout(tmp_path / "lay" / "cam.layout.toml")
    assert layout.names == ["m01", "m02", "m03", "m04"]

    worker = CaptureWorker(
        f"file:{path}?pace=fast", "cam", tracking=layout.tracking_config(), n_slots=16
    )
    worker.start()
    index, tracks = [], []
    try:
        while True:
            item = worker.get(timeout_s=30.0)
            assert item is not None, "the capture worker stalled"
            if isinstance(item, CapturedFrame):
                index.append(item.record.index)
                tracks.append(np.array(item.markers2d[:4], dtype=np.float64))
                worker.release()
            elif item.kind == "end":
                break
    finally:
        worker.stop()
    assert index == list(range(len(frames)))
    tracks = np.array(tracks)
    assert np.isfinite(tracks).all(), (
        f"markers lost in {int((~np.isfinite(tracks[..., 0])).any(axis=1).sum())} frames"
    )

    ref = reference_dots(frames)
    # m01..m04 in reading order of the reference frame are the quadrants 0..3
    have = [k for k, r in enumerate(ref) if r is not None]
    assert len(have) >= 0.95 * len(frames), f"reference found the dots in {len(have)} frames"
    diff = np.linalg.norm(tracks[have] - np.array([ref[k] for k in have]), axis=2)
    # identity: each track is nearest to the reference dot of its own quadrant
    d_all = np.linalg.norm(
        tracks[have][:, :, None] - np.array([ref[k] for k in have])[:, None], axis=3
    )
    assert (d_all.argmin(axis=2) == np.arange(4)).all()
    assert np.percentile(diff, 99) <= 0.25 and diff.max() <= 0.5, (
        f"track vs SimpleBlobDetector: 99 % {np.percentile(diff, 99):.2f} px, "
        f"max {diff.max():.2f} px"
    )

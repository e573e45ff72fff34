"""The detector and tracker rewritten for speed (compiled loops) give the same bits as before:
every field of every detection, every field of the tracker's state and updates, and the 2D
rows of the whole pipeline, against the implementations they replaced
(:mod:`tests.rig.reference_tracking`, and the vectorised NumPy one of
:mod:`tests.rig.vectorised_tracking`), on virtual-camera frames, on frames made for the edge
cases (a marker cut by the border, one leaving the frame, two merging, blobs touching
diagonally, a dot inside a ring, the LED rectangle over a dot, search rectangles at the border
and smaller than a window) and on detection streams made for the tracker's cases (markers
hidden and found again, spurious blobs, gaps in the stream, a marker far from its
prediction)."""

import cv2
import numpy as np
import pytest

from tests.rig.reference_tracking import ReferenceTracker, reference_detect_markers
from tests.rig.vectorised_tracking import VectorisedTracker, vectorised_detect_markers
from visemecap.rig.frames import open_source
from visemecap.rig.tracking import pipeline
from visemecap.rig.tracking.detect import DetectParams, detect_markers
from visemecap.rig.tracking.track import MarkerTracker, TrackParams

H, W = 120, 160


def spots(xy, peak=180.0, sigma=1.4, background=15.0, noise=2.0, seed=0):
    """Gaussian spots at ``xy`` (px) with read noise, uint8."""
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.full((H, W), background)
    for x, y in xy:
        img += peak * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma**2))
    img += np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def assert_same(image, params=None, roi=None):
    new = detect_markers(image, params, roi)
    for old in (
        reference_detect_markers(image, params, roi),
        vectorised_detect_markers(image, params, roi),
    ):
        for field in ("xy", "area", "flux", "inertia"):
            a, b = getattr(new, field), getattr(old, field)
            assert a.dtype == b.dtype and a.shape == b.shape, field
            assert a.tobytes() == b.tobytes(), field  # bit for bit
        assert (new.threshold, new.n_rejected) == (old.threshold, old.n_rejected)
    return new


def edge_case_frames():
    """(name, image, params, roi) of the cases a rewrite is likely to get wrong."""
    out = []
    # markers at the border: cut (rejected), just inside (window pushed inwards), in a corner
    border = [(0.6, 40.0), (3.2, 70.0), (W - 3.5, 20.0), (80.0, H - 0.8), (2.5, 2.5)]
    out.append(("border", spots(border), None, None))
    # a marker leaving the frame on the left, in sub-pixel steps
    for k, x in enumerate(np.arange(8.0, -3.0, -0.7)):
        out.append((f"leaving {x:.1f}", spots([(x, 60.0), (90.0, 50.0)], seed=k), None, None))
    # two markers approaching until they merge: rectangles overlap, then one blob
    for k, gap in enumerate(np.arange(9.0, -0.1, -0.75)):
        xy = [(70.0 - gap / 2, 60.0), (70.0 + gap / 2, 60.0 + 0.3 * gap)]
        out.append((f"merging {gap:.2f}", spots(xy, seed=10 + k), None, None))
    # markers inside the bounding rectangle of a streak that does not touch them (a glint
    # along an edge): rectangles overlap, pixels do not
    for k, (x, y) in enumerate(((62.0, 52.0), (64.5, 54.2), (70.0, 60.3))):
        img = spots([(x, y), (120.0, 30.0)], seed=20 + k)
        cv2.line(img, (56, 38), (80, 62), 200, 1)
        cv2.line(img, (100, 20), (100, 45), 190, 2)
        out.append((f"streak {k}", img, None, None))
    # a dot inside a ring: one external contour, the dot's pixels inside it
    img = spots([(50.0, 50.0)], peak=120.0)
    cv2.circle(img, (50, 50), 6, 200, 1)
    out.append(("ring", img, DetectParams(max_area=400, min_inertia=0.0), None))
    # the LED rectangle over part of a dot, and a blob beside it
    img = spots([(20.0, 100.0), (28.0, 104.0), (60.0, 30.0)])
    out.append(("excluded", img, DetectParams(exclude=[(14, 96, 8, 8)]), None))
    # search rectangles: at the border, inside, smaller than a blob's window, past the image
    img = spots([(4.0, 30.0), (40.3, 30.2), (41.0, 90.0), (150.0, 110.0)])
    for roi in ((0, 0, 60, 60), (30, 20, 20, 20), (36, 26, 8, 8), (120, 80, 80, 80)):
        out.append((f"roi {roi}", img, None, roi))
    # a fixed threshold, and one above every pixel
    out.append(("fixed", img, DetectParams(threshold=60), None))
    out.append(("nothing", img, DetectParams(threshold=254.5), None))
    return out


@pytest.mark.parametrize("case", edge_case_frames(), ids=lambda c: c[0])
def test_edge_cases_give_the_reference_detections_bit_for_bit(case):
    _, image, params, roi = case
    assert_same(image, params, roi)


def test_the_edge_cases_exercise_what_they_name():
    """The frames above do reach the code paths they are meant for."""
    cases = {c[0]: c for c in edge_case_frames()}
    border = detect_markers(cases["border"][1])
    assert border.n_rejected >= 2  # the dots cut by the border
    assert np.abs(border.xy - (3.2, 70.0)).max(axis=1).min() < 0.1  # the one just inside
    merging = [detect_markers(c[1]) for name, c in cases.items() if name.startswith("merging")]
    assert len(merging[0].xy) == 2 and len(merging[-1].xy) == 1
    leaving = [detect_markers(c[1]) for name, c in cases.items() if name.startswith("leaving")]
    assert len(leaving[0].xy) == 2 and len(leaving[-1].xy) == 1
    for k in range(3):
        image = cases[f"streak {k}"][1]
        assert len(detect_markers(image).xy) == 2  # the marker and the dot, not the streaks
        assert overlapping_rectangles(image, detect_markers(image).threshold) >= 2


def overlapping_rectangles(image, t) -> int:
    """How many blobs' bounding rectangles overlap another blob's."""
    _, b = cv2.threshold(image, int(t), 255, cv2.THRESH_BINARY)
    contours, _ = cv2.findContours(b, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    r = np.array([cv2.boundingRect(c) for c in contours])
    x0, y0, x1, y1 = r[:, 0], r[:, 1], r[:, 0] + r[:, 2], r[:, 1] + r[:, 3]
    o = (x0[:, None] < x1) & (x1[:, None] > x0) & (y0[:, None] < y1) & (y1[:, None] > y0)
    return int((o.sum(axis=1) > 1).sum())


@pytest.fixture(scope="module")
def sim_frames():
    """200 frames of each virtual camera, with two markers hidden for a while."""
    out = {}
    for name in ("left", "right"):
        src = open_source(f"sim:speaker?camera={name}&pace=fast&occlude=3+4@0.2:0.15", name)
        src.open()
        recs = [src.read() for _ in range(200)]
        src.close()
        out[name] = (src.tracking_config(), recs)
    return out


def test_virtual_camera_frames_give_the_reference_detections_and_rows(sim_frames, monkeypatch):
    """Whole frames and the tracker's search rectangles, then the pipeline's 2D rows with the
    reference detector and tracker swapped in."""
    for cfg, recs in sim_frames.values():
        live = pipeline.MarkerPipeline(cfg)
        rows = []
        for rec in recs:
            params = live.detect_params
            assert_same(rec.image, params)
            if live.tracker is not None:
                lo = np.floor(live.tracker.pos.min(axis=0) - cfg.roi_margin_px)
                hi = np.ceil(live.tracker.pos.max(axis=0) + cfg.roi_margin_px)
                assert_same(rec.image, params, (*lo.astype(int), *(hi - lo).astype(int)))
            rows.append(live.process(rec.image, rec.host_ns).markers2d)
        for detect, tracker in (
            (reference_detect_markers, ReferenceTracker),
            (vectorised_detect_markers, VectorisedTracker),
        ):
            with monkeypatch.context() as m:
                m.setattr(pipeline, "detect_markers", detect)
                m.setattr(pipeline, "MarkerTracker", tracker)
                ref = pipeline.MarkerPipeline(cfg)
                ref_rows = [ref.process(rec.image, rec.host_ns).markers2d for rec in recs]
            assert np.array(rows).tobytes() == np.array(ref_rows).tobytes()
        tracked = np.isfinite(np.array(rows)).all(axis=2)
        assert tracked.mean() > 0.9 and not tracked.all()  # tracked, with the occlusion


def detection_stream(seed: int, n_markers: int = 29, n_frames: int = 400):
    """(layout, [(host_ns, detections)]) of a face-like layout moving about: markers hidden
    for runs of frames, spurious blobs, detections in shuffled order, gaps in the stream, now
    and then a marker far from where it was (only the rescue pass can find it) and frames
    with no detection at all."""
    rng = np.random.default_rng(seed)
    layout = np.c_[rng.uniform(150, 350, n_markers), rng.uniform(120, 300, n_markers)]
    hidden_until = np.zeros(n_markers, int)
    frames, ns, shift = [], 10_000_000, np.zeros(2)
    for f in range(n_frames):
        ns += int(rng.choice([3_333_333, 3_333_333, 3_333_333, 10_000_000, 40_000_000]))
        shift += rng.normal(0, 0.4, 2)  # the head moves
        xy = layout + shift + 2.0 * np.sin(f / 15.0 + np.arange(n_markers))[:, None]
        xy += rng.normal(0, 0.05, xy.shape)
        start = rng.random(n_markers) < 0.02
        hidden_until[start] = f + rng.integers(1, 30, start.sum())
        shown = hidden_until <= f
        jump = rng.random(n_markers) < 0.005
        xy[jump] += rng.uniform(-20, 20, (jump.sum(), 2))
        det = np.r_[xy[shown], rng.uniform(100, 400, (rng.integers(0, 4), 2))]
        if rng.random() < 0.02:
            det = det[:0]
        frames.append((ns, det[rng.permutation(len(det))]))
    return layout, frames


@pytest.mark.parametrize("seed", range(4))
def test_tracker_gives_the_reference_updates_and_state_bit_for_bit(seed):
    layout, frames = detection_stream(seed)
    initial = layout.copy()
    initial[:3] = np.nan  # not seen in the reference frame: lost from the start
    params = TrackParams()
    trackers = [
        cls(initial, 0, params, layout_xy=layout)
        for cls in (MarkerTracker, ReferenceTracker, VectorisedTracker)
    ]
    n_rescued = n_found = 0
    for ns, det in frames:
        preds = [t.predict(ns) for t in trackers]
        ups = [t.update(det, ns) for t in trackers]
        for pred, up, t in zip(preds[1:], ups[1:], trackers[1:]):
            assert pred.tobytes() == preds[0].tobytes()
            for field in ("xy", "detection_index", "found", "lost"):
                a, b = getattr(ups[0], field), getattr(up, field)
                assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), field
            assert ups[0].n_unmatched == up.n_unmatched
            for field in ("pos", "vel", "seen", "pos_at_loss", "neigh_at_loss", "last_ns"):
                a, b = np.asarray(getattr(trackers[0], field)), np.asarray(getattr(t, field))
                assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), field
        n_found += int(ups[0].found.sum())
        # matched beyond the reacquisition gate: only the rescue pass takes those
        seen = ups[0].detection_index >= 0
        far = np.linalg.norm(ups[0].xy[seen] - preds[0][seen], axis=1) > params.reacquire_gate_px
        n_rescued += int(far.sum())
    assert n_found > 20 and n_rescued > 0  # the stream reached the cases it is made for

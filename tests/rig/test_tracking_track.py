"""Marker identity over frames (prediction + optimal assignment) and labelling to a layout."""

import numpy as np
import pytest

from visemecap.errors import InputError
from visemecap.rig.tracking.layout import label_reference
from visemecap.rig.tracking.track import MarkerTracker

PERIOD_NS = 3_333_333


def face_layout(rng, n=30):
    """Markers on a jittered grid, 20-30 px apart, like a face at 512x384."""
    gx, gy = np.meshgrid(np.arange(6) * 26.0 + 180, np.arange(5) * 28.0 + 130)
    return (np.c_[gx.ravel(), gy.ravel()] + rng.uniform(-4, 4, (30, 2)))[:n]


def moving(layout, t):
    """A head that sways and nods while the lower markers open and close (px)."""
    c = layout.mean(axis=0)
    ang = 0.08 * np.sin(2 * np.pi * 0.7 * t)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    out = (
        (layout - c) @ rot.T
        + c
        + [12 * np.sin(2 * np.pi * 0.5 * t), 6 * np.sin(2 * np.pi * 1.1 * t)]
    )
    lower = layout[:, 1] > c[1]
    out[lower, 1] += 8 * np.sin(2 * np.pi * 3.0 * t) ** 2  # the jaw
    return out


def run(layout, frames, hidden=None, spurious=0, rng=None):
    rng = rng or np.random.default_rng(0)
    hidden = hidden or (lambda k: np.zeros(len(layout), bool))
    tracker = MarkerTracker(moving(layout, 0.0), 0)
    out = []
    for k in range(1, frames):
        truth = moving(layout, k * PERIOD_NS * 1e-9)
        keep = ~hidden(k)
        det = truth[keep] + rng.normal(0, 0.05, (keep.sum(), 2))
        if spurious:
            det = np.vstack([det, rng.uniform([0, 0], [512, 384], (spurious, 2))])
        perm = rng.permutation(len(det))  # detections come in no particular order
        upd = tracker.update(det[perm], k * PERIOD_NS)
        out.append((truth, keep, upd))
    return out


def test_identities_hold_through_motion_with_spurious_blobs():
    rng = np.random.default_rng(1)
    layout = face_layout(rng)
    for truth, _keep, upd in run(layout, 600, spurious=2, rng=rng):
        err = np.linalg.norm(upd.xy - truth, axis=1)
        assert np.all(err < 0.5), "identity swap or lost marker"


def test_every_marker_is_reidentified_after_a_short_occlusion():
    rng = np.random.default_rng(2)
    layout = face_layout(rng)
    hidden_set = np.zeros(len(layout), bool)
    hidden_set[[3, 4, 10, 17]] = True  # a hand over several neighbouring markers
    occluded = range(100, 160)  # 0.2 s at 300 fps, while the head keeps moving

    def hidden(k):
        return hidden_set if k in occluded else np.zeros(len(layout), bool)

    res = run(layout, 260, hidden=hidden, rng=rng)
    for k, (truth, _keep, upd) in enumerate(res, start=1):
        if k in occluded:
            assert np.isnan(upd.xy[hidden_set]).all()
            assert np.all(np.linalg.norm(upd.xy[~hidden_set] - truth[~hidden_set], axis=1) < 0.5)
        if k == occluded.stop:
            assert upd.found[hidden_set].all()
        if k >= occluded.stop:
            assert np.all(np.linalg.norm(upd.xy - truth, axis=1) < 0.5), k


def test_a_contested_detection_goes_to_the_tracked_marker():
    tracker = MarkerTracker(np.array([[100.0, 100.0], [110.0, 100.0]]), 0)
    tracker.update(np.array([[100.0, 100.0]]), PERIOD_NS)  # marker 1 lost
    upd = tracker.update(np.array([[103.0, 100.0]]), 2 * PERIOD_NS)
    assert upd.detection_index.tolist() == [0, -1]


def test_labelling_matches_a_moved_scaled_partial_reference_frame():
    rng = np.random.default_rng(3)
    template = face_layout(rng)
    ang = np.deg2rad(12)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    truth = (template - 250) @ rot.T * 1.1 + [270, 200] + rng.normal(0, 0.3, template.shape)
    missing = np.array([2, 21])
    seen = np.setdiff1d(np.arange(len(template)), missing)
    det = np.vstack([truth[seen], [[20.0, 20.0], [500.0, 30.0], [480.0, 370.0]]])
    perm = rng.permutation(len(det))
    match = label_reference(det[perm], template)
    assert match.n_matched == len(seen)
    np.testing.assert_allclose(match.xy[seen], truth[seen])
    assert np.isnan(match.xy[missing]).all()
    assert match.rms_px < 1.0


def test_labelling_refuses_a_frame_without_the_face():
    rng = np.random.default_rng(4)
    with pytest.raises(InputError, match="blobs for a layout of 30"):
        label_reference(rng.uniform(0, 500, (5, 2)), face_layout(rng))

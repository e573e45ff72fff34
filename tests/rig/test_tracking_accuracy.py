"""Tracking against the virtual cameras' ground truth: centroid error, identities, occlusions,
LED onsets vs the true beat times (fast, not real time: the benchmark does 60 s runs)."""

import numpy as np
import pytest

from visemecap.rig.frames import open_source
from visemecap.rig.sync_check import sync_offset
from visemecap.rig.tracking.led import flash_onsets
from visemecap.rig.tracking.pipeline import MarkerPipeline


def track(uri, n_frames):
    src = open_source(uri, "cam")
    pipe = MarkerPipeline(src.tracking_config())
    src.open()
    xy, led, host = [], [], []
    while len(xy) < n_frames:
        rec = src.read(0.5)
        if rec is None:
            continue
        res = pipe.process(rec.image, rec.host_ns)
        xy.append(res.markers2d)
        led.append(res.led)
        host.append(rec.host_ns)
    src.close()
    return src, np.array(xy), np.array(led), np.array(host, np.int64), src.truth.arrays()


@pytest.fixture(scope="module")
def occluded_run():
    # markers 0 (upper lip), 6 and 7 (mouth corners) hidden for 0.1 s; 19 for 0.3 s
    uri = "sim:speaker?camera=right&pace=fast&seed=4&occlude=0+6+7@0.9:0.1;19@1.5:0.3"
    return track(uri, 660)  # 2.2 s, 3 beats after the first


def test_centroid_rmse_is_below_a_tenth_of_a_pixel_and_no_identity_swaps(occluded_run):
    _, xy, _, _, truth = occluded_run
    err = np.linalg.norm(xy - truth["xy"], axis=2)
    seen = np.isfinite(err)
    rmse = np.sqrt(np.mean(err[seen] ** 2))
    assert rmse < 0.1, rmse
    assert err[seen].max() < 1.0  # a swap would be >= the marker spacing (~15 px)
    assert not (seen & ~truth["visible"]).any()  # nothing reported where no marker was drawn


def test_every_marker_is_reidentified_after_a_short_occlusion(occluded_run):
    _, xy, _, _, truth = occluded_run
    vis = truth["visible"]
    seen = np.isfinite(xy[..., 0])
    assert (~vis).sum() == 3 * 30 + 90  # the occlusions happened
    for m in (0, 6, 7, 19):
        back = np.nonzero(~vis[:, m])[0][-1] + 1  # first frame after the occlusion
        assert seen[back:, m].all(), f"marker {m} not found again"
        assert np.abs(xy[back:, m] - truth["xy"][back:, m]).max() < 1.0
    # and the others were tracked throughout
    assert seen[vis].mean() == 1.0


def test_led_onsets_are_within_half_a_frame_of_the_true_beats(occluded_run):
    src, _, led, host, truth = occluded_run
    period_ns = 1e9 / 300
    beats_ns = src.t0_ns + np.round(src.cam.scene.beat_times_s * 1e9).astype(np.int64)
    latency_ns = src.cam.timing.latency_s * 1e9  # the camera's timestamps run this late
    for exposure in (None, src.cam.sensor.exposure_s):
        on = flash_onsets(host, led, exposure_s=exposure).onset_ns - latency_ns
        inside = beats_ns[(beats_ns > host[0] + 0.05e9) & (beats_ns < host[-1])]
        assert len(on) == len(inside) >= 3
        err = np.abs(on - inside) / period_ns
        assert err.max() < (0.5 if exposure is None else 0.05), err.max()
    res = sync_offset("right", host, led, beats_ns, exposure_s=src.cam.sensor.exposure_s)
    assert abs(res.latency_ns - latency_ns) < 0.05 * period_ns
    assert res.n_matched >= 3


def test_noisier_sensor_still_tracks_within_tolerance():
    _, xy, _, _, truth = track("sim:speaker?camera=left&pace=fast&seed=9&noise=4", 150)
    err = np.linalg.norm(xy - truth["xy"], axis=2)
    assert np.isfinite(err).all()
    assert np.sqrt(np.mean(err**2)) < 0.1

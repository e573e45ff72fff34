"""LED flash onsets with sub-frame precision, and the per-camera latency from them."""

import numpy as np

from visemecap.rig.sync_check import match_onsets, sync_offset
from visemecap.rig.tracking.led import flash_onsets, locate_led

FPS = 300.0
PERIOD = 1 / FPS


def led_trace(
    onsets_s,
    latency_s,
    exposure_s,
    rng,
    n_frames=3000,
    phase_s=0.0011,
    flash_s=0.03,
    off=12.0,
    on=230.0,
    noise=0.2,
):
    """Brightness of box exposures [k T + phase, + exposure) of a pulse train, and timestamps
    at mid-exposure plus latency (what a camera reports)."""
    start = phase_s + np.arange(n_frames) * PERIOD
    end = start + exposure_s
    lit = np.zeros(n_frames)
    for t0 in onsets_s:
        lit += np.clip(np.minimum(end, t0 + flash_s) - np.maximum(start, t0), 0, None)
    b = off + (on - off) * lit / exposure_s + rng.normal(0, noise, n_frames)
    host_ns = np.round((0.5 * (start + end) + latency_s) * 1e9).astype(np.int64)
    return host_ns, b


def test_onsets_are_within_a_small_fraction_of_a_frame():
    rng = np.random.default_rng(0)
    beats = 0.2 + np.arange(16) * 0.6 + rng.uniform(0, PERIOD, 16)  # every phase vs frames
    host_ns, b = led_trace(beats, 0.0, 0.003, rng)
    exact = flash_onsets(host_ns, b, exposure_s=0.003)
    interp = flash_onsets(host_ns, b)
    assert len(exact.onset_ns) == len(beats) == len(interp.onset_ns)
    err_exact = np.abs(exact.onset_ns * 1e-9 - beats) / PERIOD
    err_interp = np.abs(interp.onset_ns * 1e-9 - beats) / PERIOD
    assert err_exact.max() < 0.02, err_exact.max()
    # without the exposure time, interpolation is off by up to ~0.11 frame at 90 % exposure
    assert err_interp.max() < 0.15, err_interp.max()


def test_short_exposures_still_give_onsets_within_half_a_frame():
    rng = np.random.default_rng(1)
    beats = 0.1 + np.arange(10) * 0.3 + rng.uniform(0, PERIOD, 10)
    host_ns, b = led_trace(beats, 0.0, 0.0005, rng, noise=1.0)
    on = flash_onsets(host_ns, b, exposure_s=0.0005)
    assert np.abs(on.onset_ns * 1e-9 - beats).max() / PERIOD < 0.5


def test_sync_offset_recovers_latency_and_counts_missing_flashes():
    rng = np.random.default_rng(2)
    beats = 0.15 + np.arange(12) * 0.6 + rng.normal(0, 1e-4, 12)
    seen = np.delete(beats, [4])  # one flash hidden from the camera
    host_ns, b = led_trace(seen, 0.0042, 0.003, rng)
    res = sync_offset("left", host_ns, b, np.round(beats * 1e9).astype(np.int64), exposure_s=0.003)
    assert res.n_beats == 12 and res.n_matched == 11 and res.ok
    assert abs(res.latency_ns - 4.2e6) < 0.02 * PERIOD * 1e9
    assert res.spread_ns < 0.05 * PERIOD * 1e9
    assert "latency +4.2" in res.describe()


def test_match_onsets_pairs_each_beat_once():
    oi, bj = match_onsets(np.array([100, 105, 300, 1000]), np.array([101, 299, 700]), 20)
    assert oi.tolist() == [0, 2] and bj.tolist() == [0, 1]


def test_a_dark_trace_has_no_onsets():
    rng = np.random.default_rng(3)
    on = flash_onsets(np.arange(100) * 3_333_333, 12 + rng.normal(0, 1, 100))
    assert len(on.onset_ns) == 0


def test_locate_led_finds_the_flashing_square():
    rng = np.random.default_rng(4)
    stack = rng.normal(20, 2, (6, 120, 160)).astype(np.float32)
    stack[2:4, 90:102, 30:42] = 220
    x, y, w, h = locate_led(stack, size=12)
    assert (x, y, w, h) == (30, 90, 12, 12)


def test_an_edge_across_lost_frames_gives_no_onset():
    """Frames missing right where the LED lights up: that flash is skipped, the others kept."""
    fps = 300.0
    t = np.arange(600) / fps
    lit = np.zeros(600, bool)
    for onset in (0.3001, 1.2001):
        lit |= (t >= onset) & (t < onset + 0.03)
    b = np.where(lit, 200.0, 10.0)
    keep = np.ones(600, bool)
    keep[88:92] = False  # lost around the first onset (frame 90)
    host = np.round(t * 1e9).astype(np.int64)
    res = flash_onsets(host[keep], b[keep])
    assert len(res.onset_ns) == 1 and abs(res.onset_ns[0] - 1.2001e9) < 1e9 / fps

"""The click check on a click this project's simulators did not shape: the metronome firmware's
own piezo drive, run on a simulated ATmega328P (simavr), turned into a microphone signal.

The firmware's CLICK pin edges (CPU-cycle exact) give a 3.9 kHz square wave from each beat;
sampled at 48 kHz on the device clock with the stream's stamps on the same clock, the click
check must put each click within 0.1 ms of its BEAT line's device time (the burst starts a few
µs after the beat; 48 kHz samples are 21 µs apart). Skips without the AVR toolchain, fails
without it under CI, as the firmware tests do.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from visemecap.rig.audio.clicks import find_clicks
from visemecap.rig.audio.sample_clock import fit_sample_clock
from visemecap.rig.metronome.link import MetronomeLink
from visemecap.simulators.simavr_metronome import simavr_metronome, toolchain_missing

pytestmark = pytest.mark.firmware
FS = 48_000
SPM = 200


def _square_wave(edges_us: np.ndarray, levels: np.ndarray, t_us: np.ndarray) -> np.ndarray:
    """The pin's level (0/1) at times ``t_us`` from its edges (µs) and new levels."""
    i = np.searchsorted(edges_us, t_us, side="right") - 1
    return np.where(i >= 0, levels[np.maximum(i, 0)], 0).astype(np.float64)


def test_the_firmwares_own_click_is_found_on_its_beats(tmp_path):
    reason = toolchain_missing()
    if reason:
        if os.environ.get("CI"):
            pytest.fail(f"CI is set and {reason}")
        pytest.skip(reason)
    beats = []
    with simavr_metronome(0, speed=4.0, workdir=tmp_path) as sim:
        link = MetronomeLink(sim.pty_path, on_beat=beats.append, sync_interval_s=0.05)
        try:
            link.open()
            link.set_tempo(SPM)
            link.start()
            deadline = time.monotonic() + 30
            while len(beats) < 12 and time.monotonic() < deadline:
                time.sleep(0.01)
            link.stop()
            time.sleep(0.05)
        finally:
            link.close()
    click = sim.edges("CLICK")
    assert len(beats) >= 12 and click
    edges = np.array([e.device_us for e in click])
    levels = np.array([e.level for e in click])
    beat_us = np.array([b.device_us_unwrapped for b in beats], np.float64)
    # a microphone on the device clock: samples from 100 ms before the first beat
    t0 = beat_us[0] - 100_000.0
    n = int((beat_us[-1] - t0 + 50_000) * FS / 1e6)
    t_us = t0 + np.arange(n) * 1e6 / FS
    rng = np.random.default_rng(0)
    pcm = 0.5 * (_square_wave(edges, levels, t_us) - 0.5) * (t_us >= edges[0])
    pcm += 1e-3 * rng.standard_normal(n)
    block = FS // 100
    k = np.arange(0, n, block)
    clock = fit_sample_clock(k, np.round((t0 + k * 1e6 / FS) * 1e3).astype(np.int64), FS)
    res = find_clicks(pcm, FS, 0, clock, np.round(beat_us * 1e3).astype(np.int64))
    assert res.n_clicks == len(beats), res.describe()
    assert np.all((res.offsets_ns > -0.1e6) & (res.offsets_ns < 0.1e6)), res.offsets_ns
    print(res.describe())

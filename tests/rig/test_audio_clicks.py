"""The microphone's sample clock and the click check, against the virtual microphone's truth.

The virtual microphone's sample clock runs ``ppm`` fast and stamps each block with the true
time of its first sample plus a constant error and a random one; its clicks start exactly on
the beats it is given. Tolerances: the fitted rate within 2 ppm (stamps with 200 us noise over
20 s), click offsets within 0.1 ms of the stamps' constant error (the click's half-peak comes
~0.05 ms after its start; 48 kHz samples are 21 us apart).
"""

from __future__ import annotations

import numpy as np
import pytest

from visemecap.rig.audio.clicks import find_clicks
from visemecap.rig.audio.recorder import AudioRecorder
from visemecap.rig.audio.sample_clock import fit_sample_clock
from visemecap.simulators.virtual_microphone import VirtualMicrophone, spoken_syllables

FS = 48_000
T0 = 1_000_000_000_000  # host ns of the stream's first sample
PERIOD_NS = 300_000_000  # 200 spm


def _stream(mic: VirtualMicrophone, seconds: float):
    """(pcm (n,), stamps (k, 2) of (stream_sample, host_ns)) as the mic delivers them."""
    n_blocks = int(seconds * FS / mic.block)
    pcm = mic.render(0, n_blocks * mic.block)
    k = np.arange(n_blocks) * mic.block
    true = T0 + k * mic.ns_per_sample
    stamps = true + mic.latency_ns + mic.jitter_ns * mic.rng.standard_normal(n_blocks)
    return pcm, np.column_stack([k, np.round(stamps)]).astype(np.int64)


def _mic(beats, **kw) -> VirtualMicrophone:
    return VirtualMicrophone(
        samplerate=FS, speech=False, beat_times_ns=lambda: beats, t0_ns=T0, seed=1, **kw
    )


def test_the_sample_clock_recovers_the_cards_rate_and_origin():
    mic = _mic([], ppm=60.0, stamp_jitter_us=200.0)
    _pcm, st = _stream(mic, 20.0)
    clock = fit_sample_clock(st[:, 0], st[:, 1], FS)
    assert clock.ppm(FS) == pytest.approx(60.0, abs=2.0)
    # every sample's host time within 20 us of the truth over the whole stream
    k = np.array([0, 10 * FS, 19 * FS])
    err = clock.host_ns(k) - (T0 + k * mic.ns_per_sample)
    assert np.max(np.abs(err)) < 20_000


def test_one_late_callback_does_not_move_the_fit():
    mic = _mic([], ppm=0.0, stamp_jitter_us=50.0)
    _pcm, st = _stream(mic, 5.0)
    st[100, 1] += 40_000_000  # a block stamped 40 ms late
    clock = fit_sample_clock(st[:, 0], st[:, 1], FS)
    assert clock.n_stamps == len(st) - 1
    assert abs(clock.host_ns(0) - T0) < 20_000


@pytest.mark.parametrize("latency_ms", [0.0, 3.0, -2.0])
def test_the_click_check_measures_the_audio_paths_error(latency_ms):
    """Clicks on the true beats; stamps late by latency_ms: the check reports that much."""
    beats = [T0 + int(0.5e9) + i * PERIOD_NS for i in range(20)]
    mic = _mic(beats, ppm=40.0, stamp_jitter_us=100.0, latency_ms=latency_ms)
    pcm, st = _stream(mic, 7.0)
    clock = fit_sample_clock(st[:, 0], st[:, 1], FS)
    res = find_clicks(pcm, FS, 0, clock, np.array(beats), window_ms=20.0)
    assert res.n_clicks == len(beats)
    assert np.all(np.abs(res.offsets_ns - latency_ms * 1e6) < 0.1e6), res.describe()


def test_beats_without_a_click_are_not_found():
    """Beats half a period off the clicks (a wrong beat clock): nothing is matched."""
    beats = [T0 + int(0.5e9) + i * PERIOD_NS for i in range(10)]
    mic = _mic(beats)
    pcm, st = _stream(mic, 4.0)
    clock = fit_sample_clock(st[:, 0], st[:, 1], FS)
    res = find_clicks(pcm, FS, 0, clock, np.array(beats) + PERIOD_NS // 2, window_ms=20.0)
    assert res.n_clicks == 0 and not res.ok


def test_a_click_under_speech_is_found_on_its_beat():
    beats = [T0 + int(0.5e9) + i * PERIOD_NS for i in range(6)]
    mic = VirtualMicrophone(samplerate=FS, beat_times_ns=lambda: beats, t0_ns=T0, seed=2)
    if mic.voice is None:
        pytest.skip("espeak-ng is not installed")
    # speech starting on beats 1 and 2, as for a VCV take
    mic._speech.append((beats[1], mic.voice.syllable("ta")))
    mic._speech.append((beats[2], mic.voice.syllable("bat")))
    pcm, st = _stream(mic, 3.0)
    # the speech is there: 50-150 ms after beat 1 far louder than before beat 1
    at = (beats[1] - T0) * FS // 1_000_000_000
    voiced = np.sqrt(np.mean(pcm[at + FS // 20 : at + 3 * FS // 20] ** 2))
    quiet = np.sqrt(np.mean(pcm[at - 3 * FS // 20 : at - FS // 20] ** 2))
    assert voiced > 30 * quiet
    clock = fit_sample_clock(st[:, 0], st[:, 1], FS)
    res = find_clicks(pcm, FS, 0, clock, np.array(beats), window_ms=20.0)
    assert res.n_clicks == len(beats)
    assert res.max_abs_ns < 0.1e6


def test_syllables_follow_the_speakers_plans():
    assert spoken_syllables("vcv", "aBa", ("D", "a", "B", "a", "D")) == [(1, "ta"), (2, "bat")]
    assert spoken_syllables("vcv", "oCHi", ("D", "o", "CH", "i", "D")) == [
        (1, "to"),
        (2, "chit"),
    ]
    word = tuple("D i F a L e N".split())
    assert spoken_syllables("word", "DiFaLeN", word) == [(1, "di"), (2, "fa"), (3, "len")]
    assert spoken_syllables("static", "a", ("a",)) == []


def test_the_recorder_hands_over_every_block_and_checks_clicks_live():
    """Real time: the virtual microphone's thread, the recorder's thread, the click check."""
    import time

    t0 = time.monotonic_ns()
    beats = [t0 + int(0.3e9) + i * PERIOD_NS for i in range(5)]
    mic = VirtualMicrophone(samplerate=FS, speech=False, beat_times_ns=lambda: beats, t0_ns=t0)
    got = []
    rec = AudioRecorder(mic, lambda *b: got.append(b) or True)
    rec.start()
    try:
        assert rec.wait_until(beats[-1] + 50_000_000, timeout_s=10.0)
    finally:
        rec.stop()
    res = rec.check_clicks(np.array(beats), 20.0)
    assert res.n_clicks == len(beats)
    assert res.max_abs_ns < 0.2e6
    samples = [b[0] for b in got]
    assert samples == sorted(samples) and np.all(np.diff(samples) == mic.block)
    assert rec.dropped_blocks == 0


def test_rig_check_reports_the_microphones_rate_error_and_level(tmp_path):
    """``rig check`` on the virtual microphone (40 ppm fast, -60 dBFS noise): the rate error
    it reports within 20 ppm (2 s of stamps with 100 us noise), the level within 1 dB."""
    import re
    import subprocess

    from tests.rig_process import RIG

    cfg = tmp_path / "rig.toml"
    cfg.write_text(
        '[metronome]\nport = "sim"\n[recording]\nallow_no_cameras = true\n'
        '[audio]\ndevice = "sim"\n[audio.sim]\nspeech = false\n'
    )
    run = subprocess.run(
        [*RIG, "check", "--config", str(cfg), "--seconds", "2"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    ppm = float(re.search(r"\(([-+][\d.]+) ppm on the host clock\)", run.stdout).group(1))
    assert ppm == pytest.approx(40.0, abs=20.0)
    rms = float(re.search(r"level rms ([-\d.]+) dBFS", run.stdout).group(1))
    assert rms == pytest.approx(-60.0, abs=1.0)
    # the machine's own stalls while the devices ran (no camera: nothing to compare them with)
    assert re.search(
        r"^host \((a virtual machine|no hypervisor seen)\): the host took \d+ ms of CPU "
        r"\(steal\); a 1 ms sleeper at .+ woke more than 5 ms late \d+ times, longest "
        r"[\d.]+ ms$",
        run.stdout,
        re.M,
    ), run.stdout

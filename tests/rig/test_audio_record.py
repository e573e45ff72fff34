"""A session recorded with the virtual microphone through ``rig record`` (real pty, real
HDF5), its sound exported as WAV and opened in Praat (parselmouth) beside the TextGrids.

Tolerances: each take's click check within 1 ms of the mapped beats (the virtual microphone
clicks on the virtual metronome's true beats; its sample clock runs 60 ppm fast and each
block stamp has 200 us of noise); clicks found in the exported WAV within 1 ms of the take's
mapped beats (so WAV time 0 is the take's start); Praat's intensity 20 dB above the silence
before the speech at each syllable label.
"""

from __future__ import annotations

import os
import signal
import subprocess

import numpy as np
import pytest

from tests.rig_process import SIM_METRONOME_TOML, one_take_each, rig_record, spawn_collected
from visemecap.rig.audio.clicks import click_power
from visemecap.rig.audio.take_audio import take_audio
from visemecap.rig.session_file import RawSession
from visemecap.toolkit.analysis_file import AnalysisFile, AnalysisMetadata, Labels, TakeCurves
from visemecap.toolkit.cli import main as toolkit_main

SPEED = 200

CONFIG = f"""[rig]
simulated = true
{SIM_METRONOME_TOML}
[takes]
count_in_beats = 1
vcv_beats = 4
static_beats = 4
word_beats = 8

[recording]
allow_no_cameras = true
fsync = false
min_free_mb = 10

[audio]
device = "sim"
[audio.sim]
ppm = 60.0
stamp_jitter_us = 200.0
"""


def _espeak_or_skip():
    import shutil

    if shutil.which("espeak-ng") is None:
        if os.environ.get("CI"):
            pytest.fail("espeak-ng is not installed (.ci/run installs it)")
        pytest.skip("espeak-ng is not installed (apt install espeak-ng)")


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    _espeak_or_skip()
    tmp = tmp_path_factory.mktemp("audio")
    cfg = tmp / "rig.toml"
    cfg.write_text(CONFIG)
    out = tmp / "s.h5"
    run = subprocess.run(
        rig_record(cfg, out, *one_take_each(SPEED, "--plan", "all")),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    return tmp, out


def test_every_take_has_its_clicks_on_the_mapped_beats(session):
    _tmp, out = session
    with RawSession.open(out) as s:
        assert s.audio is not None and s.audio.samplerate == 48_000
        checks = s.click_checks()
        complete = [t.take_id for t in s.takes if t.status == "complete"]
        assert len(complete) == 3
        assert sorted(checks["take_id"]) == sorted(complete)
        for tid, nb, nc, mx in zip(
            checks["take_id"], checks["n_beats"], checks["n_clicks"], checks["max_abs_offset_ns"]
        ):
            assert nc == nb >= 4, tid
            assert mx <= 1e6, f"{tid}: click {mx / 1e6:.3f} ms off its beat"
        print(
            "click - beat: median",
            np.round(checks["median_offset_ns"] / 1e3, 1),
            "us; max |offset|",
            np.round(checks["max_abs_offset_ns"] / 1e3, 1),
            "us",
        )


def _clicks_in_wav(x: np.ndarray, fs: float, expected_s: np.ndarray) -> np.ndarray:
    """Onsets (s) of the click nearest each expected time (s), from the WAV alone: the
    half-peak crossing of the high-passed power within 20 ms."""
    env = click_power(x, fs)
    out = []
    for t in expected_s:
        lo, hi = int((t - 0.02) * fs), int((t + 0.02) * fs)
        if lo < 0 or hi > len(env):
            continue
        w = env[lo:hi]
        out.append((lo + int(np.argmax(w >= 0.5 * w.max()))) / fs)
    return np.array(out)


def test_the_wav_of_each_take_opens_in_praat_with_its_clicks_on_the_beats(session):
    parselmouth = pytest.importorskip("parselmouth")
    tmp, out = session
    wav = tmp / "wav"
    assert toolkit_main(["export", str(out), "--what", "audio", "--out", str(wav)]) == 0
    with RawSession.open(out) as s:
        for t in s.takes:
            snd = parselmouth.Sound(str(wav / f"{t.take_id}.wav"))
            assert snd.sampling_frequency == 48_000
            assert snd.duration == pytest.approx((t.end_ns - t.start_ns) / 1e9, abs=2e-3)
            beats = s.take_beats(t.take_id)
            expected = (beats.host_ns - t.start_ns) / 1e9
            # beats with the whole search window inside the WAV (the take starts on its first
            # beat and ends on its last)
            expected = expected[(expected >= 0.02) & (expected <= snd.duration - 0.02)]
            assert len(expected) >= 3
            found = _clicks_in_wav(snd.values[0], snd.sampling_frequency, expected)
            assert len(found) == len(expected)
            err = found - expected
            assert np.max(np.abs(err)) < 1e-3, (t.take_id, err)


def test_labels_export_writes_the_sound_beside_each_textgrid_for_praat(session):
    parselmouth = pytest.importorskip("parselmouth")
    tmp, out = session
    period = 60.0 / SPEED
    ana = tmp / "s.analysis.h5"
    with RawSession.open(out) as s:
        takes = [t for t in s.takes if t.kind == "vcv"]
        meta = AnalysisMetadata(str(out), s.metadata.session_id, "sim", SPEED, True, "x", "t")
        with AnalysisFile.create(ana, meta) as a:
            for t in takes:
                times = np.arange(0, (t.end_ns - t.start_ns) / 1e9, 1 / 60)
                seq = tuple(t.sequence)
                a.write_take(
                    TakeCurves(
                        t.take_id, t.item, "vcv", 1, SPEED, seq, times, np.zeros((len(times), 7))
                    )
                )
                # the vowels 80 ms into the syllables spoken on beats 1 and 2
                at = np.array([0.9, 1.0, 1.95, 2.0, 2.05]) * period + 0.08
                a.write_labels(t.take_id, Labels(list(seq), at, "auto", np.ones(5)))
    tg = tmp / "tg"
    assert toolkit_main(["labels", "export", str(ana), "--textgrid", str(tg)]) == 0
    for t in takes:
        grid = parselmouth.read(str(tg / f"{t.take_id}.TextGrid"))
        snd = parselmouth.Sound(str(tg / f"{t.take_id}.wav"))
        assert grid.xmax <= snd.duration + 1e-6
        intensity = snd.to_intensity(minimum_pitch=100.0)
        before = intensity.get_value(0.5 * period)  # between beat 0's click and the speech
        v1 = intensity.get_value(period + 0.08)
        v2 = intensity.get_value(2 * period + 0.12)
        assert v1 > before + 20 and v2 > before + 20, (before, v1, v2)


def test_a_killed_rig_leaves_the_finished_takes_sound_intact(tmp_path):
    _espeak_or_skip()
    cfg = tmp_path / "rig.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "k.h5"
    proc, stdout, _stderr = spawn_collected(
        rig_record(cfg, out, "--speed", str(SPEED), "--items", "3", "--reps", "1", "--no-prompt")
    )
    try:
        import time

        deadline = time.monotonic() + 180
        while sum("done (" in line for line in stdout) < 2 and time.monotonic() < deadline:
            assert proc.poll() is None, "rig ended before two takes were done"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    with RawSession.open(out) as s:
        done = [t for t in s.takes if t.status == "complete"]
        assert len(done) >= 2
        for t in done:
            a = take_audio(s, t.take_id)
            assert a.n_missing == 0
            assert len(a.pcm) == pytest.approx(48_000 * (t.end_ns - t.start_ns) / 1e9, abs=5)

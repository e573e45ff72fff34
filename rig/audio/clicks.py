"""The metronome's clicks found in the microphone signal, and their offset from the beats.

The metronome clicks on every beat. A click is a short, loud burst with most of its energy
above 1 kHz; speech under it is slower and weaker there. Each mapped beat is looked for in a
window around the sample the beat falls on (through the sample clock): the signal is
high-passed at 1 kHz (zero phase, so the onset is not delayed), its power taken (mean square
over a centred 0.25 ms), and the click's onset is where the power first reaches half the
window's peak, interpolated between samples: within 0.1 ms of the burst's first sample, for
the clicks tested. A window whose rms peak is not ``min_snr`` times the background before it
holds no click. The offset ``click - beat`` measures the audio path (stamps,
the card's latency, sound travelling from the metronome to the microphone: 1 ms per 34 cm)
together with the beat clock itself: it is the check that does not use the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from .sample_clock import SampleClock

HIGHPASS_HZ = 1000.0
ENVELOPE_MS = 0.25


@dataclass(frozen=True)
class ClickCheck:
    """Clicks found around ``n_beats`` beats.

    Attributes
    ----------
    n_beats : beats looked at.
    beat_ns : (n_clicks,) the beats whose click was found, host ns.
    offsets_ns : (n_clicks,) click onset minus mapped beat, ns.
    """

    n_beats: int
    beat_ns: np.ndarray
    offsets_ns: np.ndarray

    @property
    def n_clicks(self) -> int:
        return len(self.offsets_ns)

    @property
    def ok(self) -> bool:
        return self.n_clicks >= max(1, self.n_beats // 2)

    @property
    def median_ns(self) -> float:
        return float(np.median(self.offsets_ns)) if self.n_clicks else float("nan")

    @property
    def max_abs_ns(self) -> float:
        return float(np.max(np.abs(self.offsets_ns))) if self.n_clicks else float("nan")

    def describe(self) -> str:
        if not self.n_clicks:
            return f"no click found at {self.n_beats} beats"
        return (
            f"{self.n_clicks} clicks at {self.n_beats} beats: offset median "
            f"{self.median_ns / 1e6:+.3f} ms, max |offset| {self.max_abs_ns / 1e6:.3f} ms"
        )


def click_power(pcm: np.ndarray, samplerate: float) -> np.ndarray:
    """High-passed power (n,) of a mono signal ``pcm`` (n,): mean square over a centred
    0.25 ms (units: the signal's, squared)."""
    x = np.asarray(pcm, dtype=np.float64)
    if len(x) < 32:
        return x * x
    sos = signal.butter(4, HIGHPASS_HZ, "highpass", fs=samplerate, output="sos")
    y = signal.sosfiltfilt(sos, x)
    w = max(1, round(samplerate * ENVELOPE_MS / 1000))
    return np.convolve(y * y, np.ones(w) / w, mode="same")


def find_clicks(
    pcm: np.ndarray,
    samplerate: float,
    first_stream_sample: int,
    clock: SampleClock,
    beats_ns: np.ndarray,
    window_ms: float = 20.0,
    min_snr: float = 8.0,
) -> ClickCheck:
    """Look for a click around each beat.

    Parameters
    ----------
    pcm : (n,) or (n, channels) samples (channels are averaged); ``pcm[0]`` is stream
        sample ``first_stream_sample``.
    clock : the stream's sample clock.
    beats_ns : (k,) mapped beat times, host ns.
    window_ms : half-width of the search window around each beat, ms.
    min_snr : the window's rms peak over the median rms of the two windows before it.
    """
    x = np.asarray(pcm, dtype=np.float64)
    if x.ndim == 2:
        x = x.mean(axis=1)
    env = click_power(x, samplerate)
    half = max(1, round(samplerate * window_ms / 1000))
    beats = np.asarray(beats_ns, dtype=np.int64)
    centre = np.round(clock.stream_sample(beats) - first_stream_sample).astype(np.int64)
    found_beats, offsets = [], []
    for beat, c in zip(beats.tolist(), centre.tolist()):
        lo, hi = c - half, c + half
        if lo - 2 * half < 0 or hi > len(env):
            continue  # the window (and the background before it) is not all in the signal
        w = env[lo:hi]
        peak = float(w.max())
        background = float(np.median(env[lo - 2 * half : lo]))
        if peak <= min_snr**2 * max(background, 1e-24):
            continue
        k = int(np.argmax(w >= 0.5 * peak))
        # linear interpolation of the half-peak crossing between samples k-1 and k
        frac = 0.0
        if k > 0 and w[k] > w[k - 1]:
            frac = (0.5 * peak - w[k - 1]) / (w[k] - w[k - 1]) - 1.0
        onset = first_stream_sample + lo + k + frac
        found_beats.append(beat)
        offsets.append(float(clock.host_ns(onset)) - beat)
    return ClickCheck(len(beats), np.array(found_beats, np.int64), np.array(offsets))

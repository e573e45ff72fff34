"""A virtual microphone: the metronome's clicks on its true beats, the prompted item spoken
by espeak-ng on its beats, and background noise, delivered block by block in real time.

Its sample clock runs ``ppm`` fast against the host clock, and each block's time stamp is the
true host time of its first sample plus ``latency_ms`` and a random error of
``stamp_jitter_us``: what the rig must undo to put the sound on the beat clock. A click starts
exactly at the true beat time (the virtual metronome's ``truth``) as the firmware's piezo
drive sounds (3.9 kHz for 5.1 ms, rising in ~0.05 ms), so the rig's click check can be held
against the truth.

Speech: each syllable of the prompted item (spelled from its visemes' representative phonemes,
``t`` for the VCV carrier) is synthesised once by ``espeak-ng`` (Spanish voice, from Debian's
``espeak-ng`` package) and placed with its acoustic onset on its beat: for a VCV item ``tV1``
on beat 1 and ``CV2t`` on beat 2, for a word one (C)V syllable per beat from beat 1, as the
virtual speaker's plans say. Static takes are silent (a held posture). Without espeak-ng the
microphone still clicks and says so once in the log.
"""

from __future__ import annotations

import logging
import shutil
import subprocess
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy import signal
from scipy.io import wavfile

from visemecap.corpus import load_corpus
from visemecap.rig.audio.source import AudioBlock
from visemecap.simulators.speaker import syllable_beats

log = logging.getLogger("visemecap.simulators.virtual_microphone")

# the firmware's piezo drive: 3.9 kHz for 5.1 ms from each beat (docs/firmware.md), as a
# piezo sounds it (rising in ~0.05 ms, ringing down after the drive stops)
CLICK_HZ = 3906.25
CLICK_RISE_S = 5e-5
CLICK_DRIVE_S = 5.1e-3
CLICK_DECAY_S = 1.0e-3
CLICK_LENGTH_S = 0.010
SPEECH_PEAK = 0.25  # speech peak, full scale (the click is louder: it must be found under it)
SEND_LAG_S = 0.03  # a block is delivered this long after its last sample (a card's buffer)

# Spanish spelling of each representative phoneme (IPA) that espeak-ng reads back as it
_SPELLING = {"tʃ": "ch", "x": "j", "ɾ": "r", "k": "k", "ʎ": "ll"}


def click_waveform(t_s: np.ndarray) -> np.ndarray:
    """The click at times ``t_s`` (s) after its start (0 outside it), peak ~1."""
    t = np.asarray(t_s, dtype=np.float64)
    inside = (t >= 0) & (t < CLICK_LENGTH_S)
    tt = np.where(inside, t, 0.0)
    w = np.sin(2 * np.pi * CLICK_HZ * tt) * (1 - np.exp(-tt / CLICK_RISE_S))
    ring = np.exp(-np.maximum(tt - CLICK_DRIVE_S, 0.0) / CLICK_DECAY_S)
    return np.where(inside, w * ring, 0.0)


def spoken_syllables(kind: str, item: str, sequence) -> list[tuple[int, str]]:
    """``(beat, text)`` of every syllable a prompt is spoken as (beats from the window's first).

    >>> spoken_syllables("vcv", "aBa", ("D", "a", "B", "a", "D"))
    [(1, 'ta'), (2, 'bat')]
    """
    if kind == "static":
        return []
    visemes = load_corpus().visemes
    seq = tuple(sequence)
    if kind == "vcv":
        beats = (1, 1, 2, 2, 2)
        letters = ["t", *(_letters(visemes[v].representative) for v in seq[1:-1]), "t"]
    else:
        beats = syllable_beats(seq, lambda v: visemes[v].is_vowel)
        letters = [_letters(visemes[v].representative) for v in seq]
    out: dict[int, str] = {}
    for b, s in zip(beats, letters):
        out[b] = out.get(b, "") + s
    return sorted(out.items())


def _letters(ipa: str) -> str:
    return _SPELLING.get(ipa, ipa)


class SpeechVoice:
    """Syllables synthesised by espeak-ng at a sample rate, cached."""

    def __init__(self, voice: str, samplerate: int):
        self.voice, self.samplerate = voice, int(samplerate)
        self.available = shutil.which("espeak-ng") is not None

    @lru_cache(maxsize=256)  # noqa: B019 (one voice object per microphone, few syllables)
    def syllable(self, text: str) -> np.ndarray:
        """(n,) float samples of ``text`` from its acoustic onset, peak ``SPEECH_PEAK``."""
        with tempfile.TemporaryDirectory(prefix="visemecap-voice-") as d:
            wav = Path(d) / "s.wav"
            subprocess.run(
                ["espeak-ng", "-v", self.voice, "-s", "150", "-w", str(wav), text],
                check=True,
                capture_output=True,
                timeout=30,
            )
            fs, x = wavfile.read(wav)
        x = x.astype(np.float64)
        if x.ndim == 2:
            x = x.mean(axis=1)
        if fs != self.samplerate:
            g = np.gcd(int(fs), self.samplerate)
            x = signal.resample_poly(x, self.samplerate // g, int(fs) // g)
        peak = float(np.abs(x).max()) or 1.0
        loud = np.flatnonzero(np.abs(x) >= 0.05 * peak)
        if not len(loud):
            return np.zeros(0)
        return SPEECH_PEAK * x[loud[0] : loud[-1] + 1] / peak


class VirtualMicrophone:
    """The audio source of ``[audio] device = "sim"`` (see the module docstring).

    ``beat_times_ns``: returns recent and next true beat times (host ns) to click on; None:
    no clicks. ``t0_ns``: host time of the stream's first sample (default: when started).
    """

    stamp_kind = "adc"

    def __init__(
        self,
        samplerate: int = 48_000,
        channels: int = 1,
        block_ms: float = 10.0,
        ppm: float = 40.0,
        latency_ms: float = 0.0,
        stamp_jitter_us: float = 100.0,
        noise_dbfs: float = -60.0,
        click_dbfs: float = -6.0,
        speech: bool = True,
        voice: str = "es-419",
        seed: int = 0,
        beat_times_ns: Callable[[], list[int]] | None = None,
        t0_ns: int | None = None,
    ):
        self.samplerate, self.channels = int(samplerate), int(channels)
        self.block = max(1, round(samplerate * block_ms / 1000))
        # true host ns per sample: the card runs ppm fast
        self.ns_per_sample = 1e9 / (samplerate * (1 + ppm * 1e-6))
        self.latency_ns = latency_ms * 1e6
        self.jitter_ns = stamp_jitter_us * 1e3
        self.noise = 10 ** (noise_dbfs / 20)
        self.click = 10 ** (click_dbfs / 20)
        self.voice = SpeechVoice(voice, samplerate) if speech else None
        self.beat_times_ns = beat_times_ns
        self.t0_ns = t0_ns
        self.rng = np.random.default_rng(seed)
        self.description = f"virtual microphone ({samplerate} Hz, {channels} ch, {ppm:+g} ppm)"
        self._speech: deque = deque(maxlen=64)  # (start host ns, samples)
        self._prompts: deque = deque()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        if self.voice is not None and not self.voice.available:
            log.warning("event=no-espeak-ng the virtual microphone clicks but does not speak")
            self.voice = None

    # --- the rig's side --------------------------------------------------------------------
    def start(self, on_block: Callable[[AudioBlock], None]) -> None:
        if self.t0_ns is None:
            self.t0_ns = time.monotonic_ns()
        self._threads = [
            threading.Thread(target=self._run, args=(on_block,), name="virtual-mic", daemon=True),
            threading.Thread(target=self._speak_loop, name="virtual-mic-voice", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        for t in self._threads:
            t.join(timeout=5)

    def on_prompt(self, fields: dict, start_ns: int, end_ns: int, period_ns: float) -> None:
        """The rig prompts a take whose first beat is at ``start_ns`` (host ns)."""
        if self.voice is not None:
            self._prompts.append((fields, int(start_ns), float(period_ns)))
            self._wake.set()

    # --- inside ----------------------------------------------------------------------------
    def _speak_loop(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.5)
            self._wake.clear()
            while self._prompts:
                fields, start_ns, period_ns = self._prompts.popleft()
                try:
                    for beat, text in spoken_syllables(
                        fields["kind"], fields["item"], fields["sequence"]
                    ):
                        wave = self.voice.syllable(text)
                        self._speech.append((start_ns + beat * period_ns, wave))
                except (subprocess.SubprocessError, OSError, KeyError) as exc:
                    log.warning("event=virtual-mic-speech-failed error=%r", str(exc))

    def render(self, first_sample: int, n: int) -> np.ndarray:
        """Samples ``first_sample .. first_sample + n`` (n,) float, full scale 1."""
        t_ns = self.t0_ns + (first_sample + np.arange(n)) * self.ns_per_sample
        x = self.noise * self.rng.standard_normal(n)
        lo, hi = t_ns[0], t_ns[-1]
        for b in self.beat_times_ns() if self.beat_times_ns else ():
            if b - CLICK_LENGTH_S * 1e9 <= hi and b <= hi and b + CLICK_LENGTH_S * 1e9 >= lo:
                x += self.click * click_waveform((t_ns - b) / 1e9)
        for start, wave in list(self._speech):
            if start <= hi and start + len(wave) * 1e9 / self.samplerate >= lo:
                i = np.round((t_ns - start) * self.samplerate / 1e9).astype(np.int64)
                ok = (i >= 0) & (i < len(wave))
                x[ok] += wave[i[ok]]
        return x

    def _run(self, on_block: Callable[[AudioBlock], None]) -> None:
        k = 0
        while not self._stop.is_set():
            first_ns = self.t0_ns + k * self.ns_per_sample
            due_ns = first_ns + self.block * self.ns_per_sample + SEND_LAG_S * 1e9
            wait = (due_ns - time.monotonic_ns()) / 1e9
            if wait > 0 and self._stop.wait(wait):
                return
            x = self.render(k, self.block)
            pcm = np.clip(np.round(x * 32767), -32768, 32767).astype(np.int16)
            pcm = np.repeat(pcm[:, None], self.channels, axis=1)
            stamp = first_ns + self.latency_ns + self.jitter_ns * self.rng.standard_normal()
            on_block(AudioBlock(k, int(round(stamp)), pcm))
            k += self.block

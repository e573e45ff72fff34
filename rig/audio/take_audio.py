"""A take's sound out of a raw session, and WAV files of it.

Sample 0 of a take's sound is the stream sample at the take's ``start_ns`` on the sample clock
(:mod:`.sample_clock`), so times in the WAV are seconds from the take's start, as every time
the toolkit writes for a take (TextGrids, CSVs). Samples are kept as recorded (no
resampling); a WAV's nominal rate therefore differs from the host clock by the card's rate
error (tens of ppm: under 0.1 ms over a take). Samples lost on the way are silent.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from visemecap.atomic import atomic_open
from visemecap.errors import InputError

from .sample_clock import SampleClock, fit_sample_clock


@dataclass(frozen=True)
class TakeAudio:
    """A take's sound: ``pcm`` (n, channels) int16 from the take's start, ``samplerate``
    (Hz, nominal), the segment's ``clock``, ``n_missing`` samples lost (silent here)."""

    take_id: str
    pcm: np.ndarray
    samplerate: int
    clock: SampleClock
    n_missing: int


def session_clock(session, segment: int) -> SampleClock:
    """The sample clock of one writer segment of a session (InputError: no audio in it)."""
    b = session.audio_blocks()
    seg = b["segment"] == segment
    clock = fit_sample_clock(b["stream_sample"][seg], b["host_ns"][seg], session.audio.samplerate)
    if clock is None:
        raise InputError(f"{session.path}: no audio was recorded in writer segment {segment}")
    return clock


def take_audio(session, take_id: str) -> TakeAudio:
    """The sound of one take of an open :class:`~visemecap.rig.session_file.RawSession`."""
    start_ns, end_ns, segment = session.take_window(take_id)
    clock = session_clock(session, segment)
    b = session.audio_blocks()
    seg = b["segment"] == segment
    row, n, ss = b["row"][seg], b["n"][seg], b["stream_sample"][seg]
    s0 = int(round(float(clock.stream_sample(start_ns))))
    s1 = int(ss[-1] + n[-1]) if end_ns is None else int(round(float(clock.stream_sample(end_ns))))
    s1 = max(s1, s0)
    ch = session.audio.channels
    pcm = np.zeros((s1 - s0, ch), np.int16)
    have = np.zeros(s1 - s0, bool)
    use = np.flatnonzero((ss < s1) & (ss + n > s0))
    if len(use):
        first_row, last_row = int(row[use[0]]), int(row[use[-1]] + n[use[-1]])
        data = session.audio_samples(first_row, last_row)
        for i in use.tolist():
            lo, hi = max(int(ss[i]), s0), min(int(ss[i] + n[i]), s1)
            src = int(row[i]) - first_row + (lo - int(ss[i]))
            pcm[lo - s0 : hi - s0] = data[src : src + hi - lo]
            have[lo - s0 : hi - s0] = True
    return TakeAudio(take_id, pcm, session.audio.samplerate, clock, int((~have).sum()))


def write_wav(path: Path, audio: TakeAudio) -> None:
    """Write ``audio`` as a 16-bit PCM WAV (atomically: a crash leaves no half file)."""
    from scipy.io import wavfile

    with atomic_open(Path(path), "wb") as fh:
        wavfile.write(
            fh, audio.samplerate, audio.pcm if audio.pcm.shape[1] > 1 else audio.pcm[:, 0]
        )

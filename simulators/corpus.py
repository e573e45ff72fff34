"""A simulated recording session: the paper's protocol played by a synthetic speaker.

One session is one speaker at one speed, as the rig records it: the metronome ticks without
pause, and each take is a prompt with a two-beat count-in, then the utterance's window from a
beat to a beat, then a beat of rest. The session holds the static visemes (each held once), the
VCV corpus (9 consonants x 16 vowel pairs x repetitions) and the Table 6 words (repetitions
each), with the speaker's noise-free truth and the curves as reconstruction would measure them
(truth plus measurement noise).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from visemecap.corpus import Corpus, load_corpus
from visemecap.errors import InputError
from visemecap.frame_rate import NOMINAL_FPS
from visemecap.simulators.generators import GENERATORS, make_speaker
from visemecap.simulators.speaker import Utterance, UtterancePlan

COUNT_IN_BEATS = 2
REST_BEATS = 1
SESSION_START_NS = 10_000_000_000_000  # an arbitrary host monotonic origin (~2.8 h after boot)
DEVICE_CLOCK_PPM = 35.0  # the simulated metronome's clock error
PLAN_KINDS = ("static", "vcv", "words")


@dataclass
class SimulatedTake:
    """One take: what was prompted, where it lies in the session, and what was produced.

    ``measured_pcs`` (n_frames, 7) mm are the truth plus white measurement noise, sampled at
    ``utterance.times_s`` (seconds from the take's start).
    """

    take_id: str
    kind: str  # static | vcv | word
    item: str  # VCV item name (aNa), word text, or held viseme
    prompt: str  # what the speaker is shown (taNat, the word, the viseme)
    repetition: int  # 1-based
    speed_spm: int
    start_s: float  # take start, seconds from session start (on a beat)
    utterance: Utterance
    measured_pcs: np.ndarray

    @property
    def sequence(self) -> tuple[str, ...]:
        return self.utterance.sequence

    @property
    def end_s(self) -> float:
        return self.start_s + self.utterance.plan.duration_s

    def take_start(self, start_ns: int):
        """The raw session's record of this take's start (``start_ns`` host clock, ns)."""
        # imported here: simulating a corpus needs no rig module, writing one does
        from visemecap.rig.session_file import TakeStart

        return TakeStart(
            self.take_id,
            self.prompt,
            self.item,
            self.repetition,
            self.speed_spm,
            self.kind,
            self.sequence,
            start_ns,
        )


@dataclass
class SimulatedSession:
    speaker: str
    speed_spm: int
    seed: int
    noise_mm: float
    fps: float
    takes: list[SimulatedTake]
    beat_times_s: np.ndarray  # (n_beats,) seconds from session start
    generator: str = "task-dynamics"  # simulators.generators: the mechanism behind the curves

    @staticmethod
    def host_ns(t_s: float) -> int:
        """Host monotonic nanoseconds of ``t_s`` seconds from the session start."""
        return SESSION_START_NS + int(round(t_s * 1e9))

    def beat_host_ns(self) -> np.ndarray:
        return SESSION_START_NS + np.round(self.beat_times_s * 1e9).astype(np.int64)

    def beat_device_us(self) -> tuple[np.ndarray, np.ndarray]:
        """(wrapped uint32, unwrapped int64) device microseconds of every beat: the device
        clock runs ``DEVICE_CLOCK_PPM`` fast and its 32-bit counter wraps half-way through the
        session (so every session exercises the unwrapping)."""
        start = 2**32 - int(0.5 * self.beat_times_s[-1] * 1e6)
        unwrapped = start + np.round(
            self.beat_times_s * 1e6 * (1 + DEVICE_CLOCK_PPM * 1e-6)
        ).astype(np.int64)
        return (unwrapped % 2**32).astype(np.uint32), unwrapped


def select_items(corpus: Corpus, items: str | int | None):
    """VCV items to simulate: all (None), the first N (an int or digits), or names 'aNa,eBi'."""
    all_items = corpus.vcv_items
    if items is None:
        return all_items
    if isinstance(items, int) or str(items).isdigit():
        n = int(items)
        if n < 1:
            raise InputError("--items must be a positive count or a list of item names")
        return all_items[:n]
    return tuple(corpus.item(name.strip()) for name in str(items).split(",") if name.strip())


def simulate_session(
    speaker: str = "female",
    speed_spm: int = 100,
    *,
    seed: int = 0,
    reps: int | None = None,
    items: str | int | None = None,
    plan: tuple[str, ...] = PLAN_KINDS,
    noise_mm: float = 0.03,
    fps: float = NOMINAL_FPS,
    corpus: Corpus | None = None,
    progress=None,
    generator: str = "task-dynamics",
) -> SimulatedSession:
    """Simulate one speaker at one speed.

    Parameters
    ----------
    reps : repetitions of each VCV item and word (default: the corpus's 10).
    items : narrow the VCV items (see :func:`select_items`).
    plan : which parts to record: any of ``static``, ``vcv``, ``words``.
    noise_mm : standard deviation of the white measurement noise added to every PC, mm.
    generator : the speaker's mechanism, one of :data:`simulators.generators.GENERATORS`
        (``docs/speaker-model.md``).
    progress : optional callable(n_done, n_total) for progress display.
    """
    corpus = corpus or load_corpus()
    if speed_spm not in corpus.speeds_spm:
        raise InputError(
            f"speed {speed_spm} spm is not one of the corpus speeds {corpus.speeds_spm}"
        )
    unknown = set(plan) - set(PLAN_KINDS)
    if unknown:
        raise InputError(f"unknown plan part(s) {sorted(unknown)}; use {', '.join(PLAN_KINDS)}")
    reps = corpus.repetitions if reps is None else int(reps)
    if reps < 1:
        raise InputError("--reps must be at least 1")
    if generator not in GENERATORS:
        raise InputError(f"unknown generator {generator!r}; use one of {', '.join(GENERATORS)}")
    sp = make_speaker(generator, speaker, seed=seed, fps=fps, corpus=corpus)

    requests: list[tuple[str, str, str, str, int, UtterancePlan]] = []
    if "static" in plan:
        for v in corpus.static_visemes:
            requests.append((f"static-{v}", "static", v, v, 1, sp.static_plan(v)))
    if "vcv" in plan:
        for item in select_items(corpus, items):
            for r in range(1, reps + 1):
                requests.append(
                    (
                        f"vcv-{item.name}-r{r:02d}",
                        "vcv",
                        item.name,
                        item.prompt,
                        r,
                        sp.vcv_plan(item, speed_spm, r),
                    )
                )
    if "words" in plan:
        for word in corpus.words:
            for r in range(1, min(reps, corpus.word_repetitions) + 1):
                requests.append(
                    (
                        f"word-{word.text}-r{r:02d}",
                        "word",
                        word.text,
                        word.text,
                        r,
                        sp.word_plan(word.sequence, speed_spm, r, word.text),
                    )
                )

    period = 60.0 / speed_spm
    utterances: list[Utterance] = []
    chunk = 256
    for lo in range(0, len(requests), chunk):
        utterances += sp.speak_many([r[5] for r in requests[lo : lo + chunk]])
        if progress:
            progress(min(lo + chunk, len(requests)), len(requests))

    rng = np.random.default_rng([seed, 7919, speed_spm])
    takes: list[SimulatedTake] = []
    beat = 0
    for (take_id, kind, item, prompt, rep, pl), utt in zip(requests, utterances):
        beat += COUNT_IN_BEATS
        start = beat * period
        n_beats = int(np.ceil(pl.duration_s / period - 1e-9))
        noisy = utt.pcs + rng.normal(0.0, noise_mm, utt.pcs.shape)
        takes.append(SimulatedTake(take_id, kind, item, prompt, rep, speed_spm, start, utt, noisy))
        beat += n_beats + REST_BEATS
    beats = np.arange(beat + 1) * period
    return SimulatedSession(speaker, speed_spm, seed, noise_mm, fps, takes, beats, generator)

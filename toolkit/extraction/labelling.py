"""Automatic labelling: the instant each viseme of a take is produced, from its PC curves, the
metronome beats and the prompt.

The landmark is the one articulography uses to segment movement: the instant the articulation
slows most — the minimum of the *articulation speed* ``|dS/dt|`` over the 7 PCs of the curves
band-limited to 10 Hz (:func:`~visemecap.kinematics.articulation_speed`, the same
definition the simulator's truth uses) — a turning point, or the dwell of a pass-through. The
beats say *where* to look, the curves say *when*:

1. **Expected instants from the protocol** (take times are seconds from the take's start, which
   is on a beat; ``b_k`` is the k-th beat of the take, ``g = GAP_FRACTION`` of a beat): VCV
   ``t V C V t`` at ``b1 - g, b1, b2, b2 + g, b2 + 2g`` (V1 on a beat, C on the next, V2 after
   C, the carriers around them); words: one (C)V syllable per beat from ``b1``, the consonant
   on the beat and its vowel ``g`` later, a vowel without onset on the beat, a coda consonant
   ``g`` after its vowel; a held viseme: the middle of its hold.
2. **Speed from the noisy curves**: the articulation speed. Low-passing at 10 Hz leaves the
   speed's noise far below the depth of a dwell (the 7-D speed of the raw curve also dips for
   a few ms where one gesture hands over to the next; no measurement can place those).
3. **A window per viseme**: from half-way after the previous expected instant to half-way to
   the next (the first starts half its distance to the second, at most one gap, before it and
   never before the peak of the movement out of rest; the last ends :data:`LAST_WINDOW_S`
   after it), all shifted by the speaker's habits, measured on the session itself:
   a common lag behind the beat (the shift, searched from -20 ms to 0.35 beat, that leaves the
   most visemes with an interior speed minimum: a window that cuts through a movement puts its
   minimum on an edge), then each position's median delay plus each take's own shift
   (:func:`_habits`), a fine-tuning of each position's offset to the one that leaves the most
   visible minima (:func:`_most_visible`), then the same habits per item
   (:func:`_speaker_offsets`); a last pass centres each window on the instant found in it.
4. **The instant** is the speed minimum inside the window, to sub-frame by a parabola. It
   counts as *visible* (a turning point or dwell) when it is not on the window's edge and the
   speed rises by more than :data:`RISE_FACTOR` x the speed's noise floor on both sides of it
   within the window. An edge minimum gives the habits' centre instead; a minimum without
   that rise (e.g. in the rest before the carrier /t/) is kept as the best guess but marked
   not visible.

Confidence (0–1) = depth of the minimum (1 - speed at the minimum / largest speed in the
window) times a Gaussian of its distance from where the speaker's habits put it (the centre
before the last pass; sigma = half a gap);
:data:`INVISIBLE_CONFIDENCE` for a minimum that is not visible.

Takes that do not fit their prompt are flagged, not labelled: beats missing or irregular in
the take (``missing-beats``), a curve that never moves (``no-movement``), a held viseme with no
hold (``no-hold``), and — once the whole session is labelled — a take whose values at its
instants are far from the other repetitions of its item (over :data:`OTHER_ITEM_FACTOR` x the
session's median distance of a take to its item's median) and nearer another item's median
than :data:`FITS_OTHER_FACTOR` x that (``fits-other-item``; needs at least 3 repetitions of
each). Visually near-identical items (e.g. aKe and aDe: the tongue consonants barely show on
the face) trip it now and then: 0–3 of the 1440 takes of each clean simulated corpus; export
those for a look, and import manual labels to keep them.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from visemecap import kinematics
from visemecap.corpus import Corpus, load_corpus
from visemecap.errors import InputError
from visemecap.face_model import N_PCS

GAP_FRACTION = 0.3  # consonant -> vowel (and V2 -> carrier) interval, in beats (the protocol)
INVISIBLE_CONFIDENCE = 0.1
MOVEMENT_MIN = 1.0  # a take whose speed never exceeds this (PC units/s) did not move
HOLD_SPEED = 3.0  # a held viseme is held where the speed stays below this (PC units/s) ...
HOLD_MIN_S = 0.3  # ... for at least this long
BEAT_TOLERANCE = 0.15  # beat intervals may differ from 60/spm by this fraction
OTHER_ITEM_FACTOR = 3.0  # "far from its item": distance > this x the session's median distance
FITS_OTHER_FACTOR = 1.5  # "fits another": distance to that item's median < this x the median
MIN_REPS_FOR_CHECK = 3
LAG_RANGE_S = (-0.02, 0.20)  # the speaker's lag behind the beats is searched in this range
LAG_MAX_BEATS = 0.35  # ... and below this fraction of a beat (beyond, the pattern aliases)
MIN_TAKES_TO_TUNE = 20  # fine-tuning each position's offset needs this many takes of a kind
HABIT_PASSES = 2  # re-centre the windows on the speaker's habits this many times
LAST_WINDOW_S = 0.15  # the last viseme's window extends this far past its expected instant
RISE_FACTOR = 2.0  # a visible minimum: the speed rises by 2x the noise floor on both sides
LAST_LAG: dict = {}  # the lag found in the last call, per take kind (for reports)


@dataclass
class TakeInput:
    """One take to label. ``times_s`` (n,) s from the take's start, ``pcs`` (n, 7),
    ``beats_s`` (m,) the beats inside the take, s from its start (empty for static takes)."""

    take_id: str
    kind: str  # vcv | word | static
    item: str
    sequence: tuple[str, ...]
    speed_spm: float
    times_s: np.ndarray
    pcs: np.ndarray
    beats_s: np.ndarray


@dataclass
class TakeLabels:
    """The labeller's answer for one take: ``instants_s`` (k,), ``confidence`` (k,),
    ``visible`` (k,) bool; ``flags`` non-empty means the take was not labelled (the arrays
    then hold the expected instants for reference only)."""

    take_id: str
    visemes: tuple[str, ...]
    instants_s: np.ndarray
    confidence: np.ndarray
    visible: np.ndarray
    expected_s: np.ndarray
    values: np.ndarray | None = None  # (k, 7) smoothed PCs at the instants
    flags: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.flags


# --------------------------------------------------------------------------------------------
# the protocol
# --------------------------------------------------------------------------------------------
def syllable_beats(sequence: tuple[str, ...], corpus: Corpus) -> list[int]:
    """For each viseme of a word, the beat (1-based within the take) its syllable is on:
    one (C)V syllable per beat, a coda consonant with the syllable before it."""
    beats, beat = [], 0
    vowel = [corpus.visemes[v].is_vowel for v in sequence]
    for i, v in enumerate(vowel):
        if not v:
            coda = i == len(sequence) - 1 or not vowel[i + 1]
            if not coda:
                beat += 1
        elif not (i > 0 and not vowel[i - 1]):
            beat += 1
        beats.append(beat)
    return beats


def expected_instants(
    kind: str,
    sequence: tuple[str, ...],
    beats_s: np.ndarray,
    period: float,
    duration_s: float,
    corpus: Corpus,
) -> np.ndarray:
    """Where the protocol puts each viseme (k,) s from the take's start (see module doc)."""
    g = GAP_FRACTION * period
    if kind == "static":
        return np.array([duration_s / 2])
    if kind == "vcv":
        b1, b2 = beats_s[1], beats_s[2]
        return np.array([b1 - g, b1, b2, b2 + g, b2 + 2 * g])
    sb = syllable_beats(sequence, corpus)
    vowel = [corpus.visemes[v].is_vowel for v in sequence]
    out = np.empty(len(sequence))
    for i, (v, b) in enumerate(zip(vowel, sb)):
        if v:
            onset = i > 0 and not vowel[i - 1] and sb[i - 1] == b
            out[i] = beats_s[b] + (g if onset else 0.0)
        else:
            coda = i == len(sequence) - 1 or not vowel[i + 1]
            out[i] = out[i - 1] + g if coda else beats_s[b]
    return out


def beats_needed(kind: str, sequence: tuple[str, ...], corpus: Corpus) -> int:
    if kind == "static":
        return 0
    if kind == "vcv":
        return 3
    return max(syllable_beats(sequence, corpus)) + 1


def check_beats(beats_s: np.ndarray, period: float, needed: int, duration_s: float) -> str | None:
    """None when beats 0..needed-1 of the take are there and regular, else the problem."""
    b = np.asarray(beats_s, float)
    if needed == 0:
        return None
    if len(b) < needed:
        return f"{len(b)} beats in the take, the prompt needs {needed}"
    if abs(b[0]) > BEAT_TOLERANCE * period:
        return f"first beat {b[0] * 1e3:.0f} ms after the take start (the take starts on a beat)"
    d = np.diff(b[: max(needed, int(duration_s / period))])
    bad = np.flatnonzero(np.abs(d - period) > BEAT_TOLERANCE * period)
    if len(bad):
        return (
            f"beat interval {d[bad[0]] * 1e3:.0f} ms after beat {bad[0]} (expected "
            f"{period * 1e3:.0f} ms): a beat is missing or spurious"
        )
    return None


# --------------------------------------------------------------------------------------------
# finding the instants
# --------------------------------------------------------------------------------------------
def _windows(expected: np.ndarray, gap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Search windows (B, k) around expected instants (B, k): neighbouring windows meet
    half-way between the two expected instants; the first starts half its distance to the
    second, at most one gap (``gap`` (B,) s), before it (a word that opens on a vowel has its
    second syllable a beat later, and the rest before the word is slower than any vowel); the
    last ends :data:`LAST_WINDOW_S` after its expected instant. (Meeting at the fastest moment
    between them instead was tried and was worse: the peak of a transition is not always
    between the expected instants.)"""
    mid = 0.5 * (expected[:, 1:] + expected[:, :-1])
    first = (
        np.minimum(0.5 * (expected[:, 1:2] - expected[:, :1]), gap[:, None])
        if expected.shape[1] > 1
        else 0.5 * gap[:, None]
    )
    lo = np.concatenate([expected[:, :1] - first, mid], axis=1)
    hi = np.concatenate([mid, expected[:, -1:] + LAST_WINDOW_S], axis=1)
    return lo, hi


def _minima(
    speed: np.ndarray,
    t0: np.ndarray,
    fps: float,
    lo_s: np.ndarray,
    hi_s: np.ndarray,
    rise: float = 0.0,
):
    """Speed minimum (B, k) inside each window: sub-frame instant, interior?, depth, visible?.

    Interior: not on the window's edge. Visible: interior, and the speed rises by more than
    ``rise`` on *both* sides of it within the window (a slow stretch of rest before the
    movement starts is not a turning point, though its slowest moment is still the best
    guess of the instant)."""
    b_n, n = speed.shape
    k = lo_s.shape[1]
    frames = np.arange(n)
    lo = np.clip(np.ceil((lo_s - t0[:, None]) * fps).astype(int), 1, n - 2)
    hi = np.clip(np.floor((hi_s - t0[:, None]) * fps).astype(int), 1, n - 2)
    hi = np.maximum(hi, lo)
    idx = np.empty((b_n, k), int)
    peak = np.empty((b_n, k))
    sides = np.empty((b_n, k))
    for j in range(k):  # (B, n) at a time keeps the temporaries small
        inside = (frames >= lo[:, j, None]) & (frames <= hi[:, j, None])
        idx[:, j] = np.where(inside, speed, np.inf).argmin(axis=1)
        peak[:, j] = np.where(inside, speed, -np.inf).max(axis=1)
        left = np.where(inside & (frames <= idx[:, j, None]), speed, -np.inf).max(axis=1)
        right = np.where(inside & (frames >= idx[:, j, None]), speed, -np.inf).max(axis=1)
        sides[:, j] = np.minimum(left, right)
    rows = np.arange(b_n)[:, None]
    interior = (idx > lo) & (idx < hi)
    visible = interior & (sides - speed[rows, idx] > rise)
    s0 = speed[rows, idx - 1]
    s1 = speed[rows, idx]
    s2 = speed[rows, idx + 1]
    den = s0 - 2 * s1 + s2
    frac = np.where(den > 0, 0.5 * (s0 - s2) / np.where(den > 0, den, 1.0), 0.0)
    frac = np.clip(frac, -0.5, 0.5)
    inst = t0[:, None] + (idx + frac) / fps
    depth = np.clip(1.0 - s1 / np.maximum(peak, 1e-12), 0.0, 1.0)
    return inst, interior, depth, visible


def _session_lag(speed, t0, fps, expected, gap) -> float:
    """The speaker's lag behind the protocol's instants (s): the shift of the search windows
    that leaves the most visemes with an interior speed minimum (windows that cut through a
    movement put its minimum on an edge). Grid search on up to 120 takes."""
    sub = np.linspace(0, len(speed) - 1, min(len(speed), 120)).astype(int)
    top = min(LAG_RANGE_S[1], LAG_MAX_BEATS * float(np.median(gap)) / GAP_FRACTION)

    def best_of(lags):
        scores = []
        for lag in lags:
            lo, hi = _windows(expected[sub] + lag, gap[sub])
            _, interior, depth, _ = _minima(speed[sub], t0[sub], fps, lo, hi)
            scores.append(interior.mean() + 1e-3 * depth.mean())  # depth only breaks ties
        return float(lags[int(np.argmax(scores))])

    coarse = best_of(np.arange(LAG_RANGE_S[0], top + 1e-9, 0.01))  # then 2.5 ms around it
    return best_of(
        np.arange(max(coarse - 0.01, LAG_RANGE_S[0]), min(coarse + 0.01, top) + 1e-9, 0.0025)
    )


def _habits(delay: np.ndarray, visible: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Where to centre each take's windows next (B, k) s after the protocol's instants: the
    speaker's median delay at each position (the first vowel of a VCV comes ~0.1 s after its
    beat at 200 spm, the consonant nearly on it) plus the take's own shift (a take said a
    little late moves all its visemes), both measured on the visible instants found so far
    (``delay`` (B, k) = found - expected). A position seen fewer than
    :data:`MIN_REPS_FOR_CHECK` times takes the median over the takes of its ``current``
    (B, k) offsets less their new shifts; a take with fewer than 2 visible visemes is not
    shifted."""
    d = np.where(visible, delay, np.nan)
    with warnings.catch_warnings():  # all-NaN columns and rows are masked below
        warnings.simplefilter("ignore", RuntimeWarning)
        shift = np.nanmedian(d - np.nanmedian(d, axis=0), axis=1)
        shift = np.where(visible.sum(axis=1) >= 2, np.nan_to_num(shift), 0.0)
        position = np.nanmedian(d - shift[:, None], axis=0)
    seen = visible.sum(axis=0) >= MIN_REPS_FOR_CHECK
    base = np.where(seen, position, np.median(current - shift[:, None], axis=0))
    return base[None, :] + shift[:, None]


def _most_visible(speed, t0, fps, expected, gap, offsets, rise) -> np.ndarray:
    """Fine-tune each position's offset (coordinate ascent, ±30 ms by 10 ms, twice) to the
    one that leaves the most visible minima over the whole sequence, on up to 200 takes. (The
    median delay of the instants found is biased toward the window it was found with: a
    viseme produced beyond its window's edge is not found, so it does not pull the window.)"""
    sub = np.linspace(0, len(speed) - 1, min(len(speed), 200)).astype(int)
    out = offsets.copy()
    steps = np.arange(-3, 4) * 0.01
    for _ in range(2):
        for j in range(expected.shape[1]):
            scores = []
            for d in steps:
                trial = out[sub].copy()
                trial[:, j] += d
                vis = _locate(speed[sub], t0[sub], fps, expected[sub], gap[sub], trial, rise)[4]
                scores.append(vis.sum() - 1e-3 * abs(d))  # ties: the smaller move
            out[:, j] += steps[int(np.argmax(scores))]
    return out


def _first_movement_peak(speed, t0, fps, lo_s, until_s) -> np.ndarray:
    """Per take (B,), the fastest moment between ``lo_s`` and ``until_s`` (B,) s: the first
    viseme is produced at the end of the movement out of rest, so its search starts at that
    movement's peak, never in the stillness before it."""
    frames = np.arange(speed.shape[1])
    a = np.ceil((lo_s - t0) * fps)[:, None]
    b = np.floor((until_s - t0) * fps)[:, None]
    inside = (frames >= a) & (frames <= b)
    peak = np.where(inside, speed, -np.inf).argmax(axis=1)
    return np.where(inside.any(axis=1), np.maximum(lo_s, t0 + peak / fps), lo_s)


def _speaker_offsets(speed, t0, fps, expected, gap, rise, items) -> tuple[np.ndarray, float]:
    """Where to centre the windows of a stack of takes, (B, k) s after the protocol's
    instants, learnt from the takes themselves (``items`` (B,) ints say which are
    repetitions of one item), and the common lag (s):

    1. the common lag behind the beats (:func:`_session_lag`);
    2. :data:`HABIT_PASSES` x: each position's median delay and each take's shift
       (:func:`_habits`);
    3. each position's offset fine-tuned to leave the most visible minima
       (:func:`_most_visible`, with :data:`MIN_TAKES_TO_TUNE` takes or more);
    4. :data:`HABIT_PASSES` x: the same habits per item (a closure from /a/ takes longer
       than one from /i/; an item's consonant may be seen at its closure or at the turn
       that starts it)."""
    lag = _session_lag(speed, t0, fps, expected, gap)
    offsets = np.full(expected.shape, lag)
    for _ in range(HABIT_PASSES):
        _, found, _, _, vis = _locate(speed, t0, fps, expected, gap, offsets, rise)
        offsets = _habits(found - expected, vis, offsets)
    if len(speed) >= MIN_TAKES_TO_TUNE:
        offsets = _most_visible(speed, t0, fps, expected, gap, offsets, rise)
    for _ in range(HABIT_PASSES):
        _, found, _, _, vis = _locate(speed, t0, fps, expected, gap, offsets, rise)
        for item in np.unique(items):
            r = items == item
            offsets[r] = _habits(found[r] - expected[r], vis[r], offsets[r])
    return offsets, lag


def _locate(speed, t0, fps, expected, gap, offsets, rise):
    """One labelling pass for a stack of takes with the same sequence shape."""
    exp = expected + offsets
    lo, hi = _windows(exp, gap)
    lo[:, 0] = _first_movement_peak(speed, t0, fps, lo[:, 0], exp[:, 0])
    inst, interior, depth, visible = _minima(speed, t0, fps, lo, hi, rise)
    return exp, inst, interior, depth, visible


def _hold_instant(speed: np.ndarray, times: np.ndarray) -> tuple[float | None, float]:
    """Middle of the longest stretch with speed below HOLD_SPEED or 2.5 x the take's median
    speed, whichever is larger (a held take is still most of the time, so its median speed
    is the noise floor), and its length (s)."""
    still = speed < max(HOLD_SPEED, 2.5 * float(np.median(speed)))
    if not still.any():
        return None, 0.0
    edges = np.diff(np.concatenate([[0], still.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    j = int(np.argmax(ends - starts))
    a, b = starts[j], ends[j] - 1
    return 0.5 * (times[a] + times[b]), times[b] - times[a]


def label_takes(
    takes: list[TakeInput], corpus: Corpus | None = None, check_items: bool = True
) -> list[TakeLabels]:
    """Label many takes of one session (one speaker, one speed) at once.

    Parameters
    ----------
    takes : the session's takes (VCV, word and static).
    check_items : compare each take with the other repetitions of its item and flag those that
        fit another item better (``fits-other-item``).

    Returns
    -------
    One :class:`TakeLabels` per take, in order. Flagged takes have ``flags``.

    Raises
    ------
    InputError
        a take without PC curves or whose sequence is not made of Table 2 visemes.
    """
    corpus = corpus or load_corpus()
    out: list[TakeLabels | None] = [None] * len(takes)
    groups: dict[tuple, list[int]] = {}
    for i, t in enumerate(takes):
        pcs = np.asarray(t.pcs)
        if pcs.ndim != 2 or pcs.shape[0] < 8 or pcs.shape[1] != N_PCS or len(t.times_s) != len(pcs):
            raise InputError(
                f"take {t.take_id}: no usable PC curves (shape {pcs.shape}, "
                f"{len(t.times_s)} times); reconstruct the session first"
            )
        if not t.sequence:  # no sequence stored: map the prompt (notation or spelling)
            from .spelling import text_to_visemes

            try:
                t.sequence = text_to_visemes(t.item, corpus=corpus)
                if t.kind == "vcv" and len(t.sequence) == 3:  # item "aNa": add the carriers
                    t.sequence = (corpus.carrier, *t.sequence, corpus.carrier)
            except InputError as exc:
                raise InputError(
                    f"take {t.take_id}: its prompt has no viseme mapping: {exc}"
                ) from None
        for v in t.sequence:
            if v not in corpus.visemes:
                raise InputError(
                    f"take {t.take_id}: prompt {t.item!r} has viseme {v!r}, which "
                    f"is not in Table 2 ({', '.join(corpus.visemes)})"
                )
        if t.kind not in ("vcv", "word", "static"):
            raise InputError(f"take {t.take_id}: unknown kind {t.kind!r} (vcv | word | static)")
        if t.kind == "vcv" and len(t.sequence) != 5:
            raise InputError(
                f"take {t.take_id}: a VCV take has 5 visemes (t V C V t), "
                f"prompt {t.item!r} has {len(t.sequence)}"
            )
        groups.setdefault(
            (t.kind, len(t.sequence), len(t.times_s))
            if t.kind == "vcv"
            else (t.kind, t.sequence, len(t.times_s)),
            [],
        ).append(i)

    for idx in groups.values():
        for i, lab in zip(idx, _label_group([takes[i] for i in idx], corpus)):
            out[i] = lab
    labels = [o for o in out if o is not None]
    if check_items:
        _check_items(takes, labels)
    return labels


def _label_group(takes: list[TakeInput], corpus: Corpus) -> list[TakeLabels]:
    """Takes of one kind with the same sequence length and frame count."""
    times = np.stack([np.asarray(t.times_s, float) for t in takes])
    fps = float(1.0 / np.median(np.diff(times[0])))
    pcs = np.stack([np.asarray(t.pcs, float) for t in takes])
    speed = kinematics.articulation_speed(pcs, fps)  # (B, n)
    results: list[TakeLabels] = []
    kind = takes[0].kind
    if kind == "static":
        for t, sp, tm in zip(takes, speed, times):
            dur = tm[-1] - tm[0]
            mid, length = _hold_instant(sp, tm)
            exp = np.array([tm[0] + dur / 2])
            flags = []
            if sp.max() < MOVEMENT_MIN:
                flags.append("no-movement")  # a static take still leaves rest and returns
            if mid is None or length < HOLD_MIN_S:
                flags.append(
                    f"no-hold: the curve is still for {length:.2f} s at most "
                    f"(a held viseme needs {HOLD_MIN_S} s)"
                )
            inst = exp if mid is None else np.array([mid])
            results.append(
                TakeLabels(
                    t.take_id,
                    t.sequence,
                    inst,
                    np.array([1.0 if mid else 0.0]),
                    np.array([mid is not None]),
                    exp,
                    None,
                    flags,
                )
            )
        return results

    period = np.array([60.0 / t.speed_spm for t in takes])
    gap = GAP_FRACTION * period
    expected = np.full((len(takes), len(takes[0].sequence)), np.nan)
    flags: list[list[str]] = [[] for _ in takes]
    for b, t in enumerate(takes):
        need = beats_needed(kind, t.sequence, corpus)
        problem = check_beats(t.beats_s, period[b], need, times[b, -1] - times[b, 0])
        if problem:
            flags[b].append(f"missing-beats: {problem}")
            continue
        if speed[b].max() < MOVEMENT_MIN:
            flags[b].append("no-movement: the curves do not move during the take")
        expected[b] = expected_instants(
            kind, t.sequence, np.asarray(t.beats_s, float), period[b], times[b, -1], corpus
        )
    good = np.array([not f for f in flags])  # flagged takes do not teach the habits
    t0 = times[:, 0]
    k = expected.shape[1]
    inst = np.tile(expected, 1)
    interior = np.zeros_like(expected, bool)
    depth = np.zeros_like(expected)
    exp_used = expected.copy()
    visible = np.zeros_like(expected, bool)
    if good.any():
        g = np.flatnonzero(good)
        # the speed's noise floor: takes start and end at rest, so their slowest tenth is noise
        rise = RISE_FACTOR * float(np.percentile(speed[g], 10))
        items = np.unique([takes[b].item for b in g], return_inverse=True)[1]
        offsets, LAST_LAG[kind] = _speaker_offsets(
            speed[g], t0[g], fps, expected[g], gap[g], rise, items
        )
        habit, i_, it, dp, vis = _locate(speed[g], t0[g], fps, expected[g], gap[g], offsets, rise)
        # a last pass centres each window on the instant found in it: the edges then follow
        # this take's own timing of each viseme, not only the speaker's habits (which stay the
        # reference for the confidence and for visemes without a minimum)
        _, i_, it, dp, vis = _locate(
            speed[g], t0[g], fps, expected[g], gap[g], np.where(vis, i_, habit) - expected[g], rise
        )
        exp_used[g], inst[g], interior[g], depth[g], visible[g] = habit, i_, it, dp, vis
    final = np.where(interior, inst, exp_used)
    fin = np.nan_to_num(final, nan=t0[0])
    x = np.clip(np.round((fin - t0[:, None]) * fps).astype(int), 0, pcs.shape[1] - 1)
    values = kinematics.smooth(pcs, fps)[np.arange(len(takes))[:, None], x]  # (B, k, 7)
    for b, t in enumerate(takes):
        ins = final[b]
        conf = np.where(
            visible[b],
            depth[b] * np.exp(-0.5 * ((inst[b] - exp_used[b]) / (0.5 * gap[b])) ** 2),
            INVISIBLE_CONFIDENCE,
        )
        if flags[b]:
            conf = np.zeros(k)
        results.append(
            TakeLabels(
                t.take_id,
                t.sequence,
                ins,
                np.clip(conf, 0, 1),
                visible[b].copy(),
                exp_used[b].copy(),
                values[b],
                flags[b],
            )
        )
    return results


def _check_items(takes: list[TakeInput], labels: list[TakeLabels]) -> None:
    """Flag takes whose values at their instants fit another item better than their own."""
    by_kind: dict[tuple, list[int]] = {}
    for i, (t, lab) in enumerate(zip(takes, labels)):
        if t.kind != "static" and lab.ok:
            by_kind.setdefault((t.kind, len(t.sequence)), []).append(i)
    for idx in by_kind.values():
        # every viseme, carriers included: the item's own visemes alone make visually close
        # items (the tongue consonants D J K L N R) look like outliers of each other
        feats = np.array([labels[i].values.ravel() for i in idx])
        items = np.array([takes[i].item for i in idx])
        names, inv = np.unique(items, return_inverse=True)
        reps = np.bincount(inv)
        order = np.argsort(inv, kind="stable")
        bounds = np.searchsorted(inv[order], np.arange(len(names) + 1))
        centres = np.array(
            [np.median(feats[order[a:b]], axis=0) for a, b in zip(bounds[:-1], bounds[1:])]
        )
        # squared distances by the expansion |f|^2 - 2 f.c + |c|^2 (one matrix product)
        d2 = (
            np.einsum("mf,mf->m", feats, feats)[:, None]
            - 2 * feats @ centres.T
            + np.einsum("uf,uf->u", centres, centres)[None, :]
        )
        dist = np.sqrt(np.maximum(d2, 0.0))  # (m, items)
        own = dist[np.arange(len(idx)), inv]
        enough = reps[inv] >= MIN_REPS_FOR_CHECK
        if not enough.any():
            continue
        scale = np.median(own[enough])
        other = np.where(np.arange(len(names))[None, :] == inv[:, None], np.inf, dist)
        best = other.argmin(axis=1)
        near = other[np.arange(len(idx)), best]
        # far from its own item, and as near another item as a repetition of it usually is
        bad = (
            enough
            & (own > OTHER_ITEM_FACTOR * scale)
            & (near < FITS_OTHER_FACTOR * scale)
            & (reps[best] >= MIN_REPS_FOR_CHECK)
        )
        for m in np.flatnonzero(bad):
            lab = labels[idx[m]]
            lab.flags.append(
                f"fits-other-item: the curves are {own[m] / scale:.1f}x further from "
                f"the other repetitions of {items[m]} than is usual, and fit "
                f"{names[best[m]]} ({near[m] / scale:.1f}x)"
            )
            lab.confidence = np.zeros_like(lab.confidence)

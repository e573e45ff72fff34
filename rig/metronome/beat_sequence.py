"""Beats checked by their numbers: which ``BEAT n t_us`` lines belong to the running sequence.

After ``START`` the device numbers its beats from 0, beat ``n`` due ``n`` periods after beat 0
on its own counter (``round(k · 60e6 / spm)`` µs, no drift between the two numbers: both are
the device's). So a beat's number and its time must agree with the last accepted beat:

- the first beat after ``OK START <t>`` must lie ``n`` periods after ``t``, give or take
  ``TOLERANCE_US``, plus at most ``START_LEAD_US`` (a device may report the instant START was
  applied rather than beat 0's time) and one frame period when a frame trigger runs (beat 0
  then waits for a pulse);
- every later beat must have a larger number than the last accepted one, and its time must lie
  ``n - n_last`` periods after it, within ``TOLERANCE_US``. After ``OK TEMPO`` while running,
  the next accepted beat may be spaced by any mix of the old and the new period (devices
  switch at the next beat).

A skipped number is a gap (``missing`` of the next accepted beat); a repeated, backwards or
off-tempo number is rejected, counted by reason, and never reaches the take loop; a beat
before any ``OK START`` (a device left running by an earlier program) is rejected as
``unstarted``. Without a known tempo only the order of numbers and times is checked.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: how far a beat's time may be from ``n`` periods after the last accepted beat, µs (counter
#: resolution and per-beat rounding are a few µs; a device stamping beats from its main loop
#: may be late by a loop pass; the shortest period, at 600 spm, is 100,000 µs)
TOLERANCE_US = 2_000
#: how long after the ``OK START`` time beat 0 may come, µs (a frame period is added while a
#: frame trigger runs)
START_LEAD_US = 100_000

REJECT_REASONS = ("repeated", "backwards", "off_tempo", "unstarted")


@dataclass(frozen=True)
class Verdict:
    """What :meth:`BeatSequence.check` decided: ``accepted``, and if not, ``reason`` (one of
    :data:`REJECT_REASONS`); ``missing``: numbers skipped before an accepted beat."""

    accepted: bool
    reason: str = ""
    missing: int = 0


@dataclass
class BeatSequence:
    """The beat numbering of the run since the last ``OK START`` (see the module docstring).

    Feed it the device's replies as the reader thread parses them (:meth:`started`,
    :meth:`tempo`, :meth:`stopped`) and every beat (:meth:`check`); times are on the unwrapped
    device counter, µs.
    """

    period_us: float | None = None
    run: int = 0  # START replies seen: a beat's run tells sequences apart
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECT_REASONS, 0))
    missing: int = 0  # numbers skipped, over all runs
    _start_us: int | None = None
    _lead_us: float = START_LEAD_US
    _last: tuple[int, int] | None = None  # (n, t_us) of the last accepted beat
    _old_period_us: float | None = None  # the period before a TEMPO while running

    def started(self, start_us: int, frame_period_us: float = 0.0) -> None:
        """``OK START <t>``: a new run, beats numbered from 0."""
        self.run += 1
        self._start_us, self._last, self._old_period_us = start_us, None, None
        self._lead_us = START_LEAD_US + frame_period_us

    def stopped(self) -> None:
        """``OK STOP``: no beat belongs to a run until the next START."""
        self._start_us, self._last = None, None

    def tempo(self, spm: int) -> None:
        """``OK TEMPO <spm>``: the period from the next beat on."""
        if self._start_us is not None and self.period_us is not None:
            self._old_period_us = self.period_us
        self.period_us = 60e6 / spm

    def check(self, n: int, t_us: int) -> Verdict:
        """Accept or reject beat ``n`` at device time ``t_us`` (unwrapped); counts rejects."""
        v = self._verdict(n, t_us)
        if v.accepted:
            self._last, self._old_period_us = (n, t_us), None
            self.missing += v.missing
        else:
            self.rejected[v.reason] += 1
        return v

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def _verdict(self, n: int, t_us: int) -> Verdict:
        if self._start_us is None:
            return Verdict(False, "unstarted")
        periods = [p for p in (self.period_us, self._old_period_us) if p is not None]
        if self._last is None:
            if not periods:
                ok = t_us >= self._start_us - TOLERANCE_US
            else:
                early = min(t_us - self._start_us - n * p for p in periods)
                late = max(t_us - self._start_us - n * p for p in periods)
                ok = late >= -TOLERANCE_US and early <= self._lead_us + TOLERANCE_US
            return Verdict(True, missing=n) if ok else Verdict(False, "off_tempo")
        last_n, last_t = self._last
        if n == last_n:
            return Verdict(False, "repeated")
        if n < last_n:
            return Verdict(False, "backwards")
        k, span = n - last_n, t_us - last_t
        if not periods:
            ok = span > 0
        else:
            ok = (
                min(k * p for p in periods) - TOLERANCE_US
                <= span
                <= max(k * p for p in periods) + TOLERANCE_US
            )
        return Verdict(True, missing=k - 1) if ok else Verdict(False, "off_tempo")

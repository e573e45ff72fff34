"""The take protocol: prompt, count-in on the beats, record from a beat to a beat, decide.

For every plan entry the speaker sees the prompt (``say 'taNat'``) and a count-in of
``count_in_beats`` beats; the take starts on the next beat and ends ``beats_for(kind)``
beats later (``start_ns``/``end_ns`` are those beats' mapped host times).

Beats are counted by the device's numbers (``Beat.n``, checked by the link), not by how many
arrived: the count-in starts on the first beat after the prompt, number ``f``; the take starts
on beat ``f + count_in_beats`` (or the first one received after it, if that one was lost: the
count-in was one beat longer, nothing was recorded yet) and ends on beat ``start + beats``.
Beat numbers in between that never arrived are the take's gaps (:class:`TakeBeats`, stored
with the take): the take is complete and flagged with them, unless a gap covers a *required*
beat (:func:`required_beats`): the end beat (the take's window is measured on two beats the
device sent) or a beat the prompt's visemes are mapped to (the labeller looks for them
there). Such a take ends ``aborted`` (with a lost end beat, on the next beat that came, its
window interpolated to the lost beat's time) and the item is recorded again. A beat of
another START (the device restarted its numbering) aborts the take.

Then the operator answers (a line on the operator's input):

========  =====================================================================
Enter/n   accept, go on
r         redo this item: a new take that ``supersedes`` this one (kept, never deleted)
s         skip the next item (it stays missing; a resumed session records it)
p         pause until the next line
q         quit (a resumed session continues with what is missing)
========  =====================================================================

The same commands come from any other operator input through :meth:`Operator.push` (the
browser console's buttons). Displays follow the protocol through :class:`Cue` records
(prompt, count-in, recording, done) given to the session's optional ``cue`` method.

With ``no_prompt`` the protocol never waits for the operator (commands typed are still
obeyed between takes). A device failure aborts the take with its reason; the protocol waits
until the devices are back and records the item again. A fatal condition (signal, low disk,
writer failure, ``--duration``) aborts the take and ends the session.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass, replace
from typing import Protocol

from visemecap.rig.config import TakeConfig
from visemecap.rig.metronome.link import Beat
from visemecap.rig.plan import PlanEntry, attempts, remaining
from visemecap.rig.session_file import TakeBeats, TakeStart

log = logging.getLogger(__name__)

COMMANDS = {"": "next", "n": "next", "r": "redo", "s": "skip", "p": "pause", "q": "quit"}
ACTIONS = ("next", "redo", "skip", "pause", "quit")


class Stop(Exception):
    """End the session: ``reason`` for the log and the aborted take, ``exit_code`` for the CLI."""

    def __init__(self, reason: str, exit_code: int = 0):
        super().__init__(reason)
        self.reason, self.exit_code = reason, exit_code


class Abort(Exception):
    """Abort the current take (a device failed); the session goes on."""


@dataclass(frozen=True)
class Problem:
    """Why takes can not go on: a device failure (``fatal`` False: abort the take, wait) or
    the end of the session (``fatal``: signal, low disk, writer failure, duration)."""

    reason: str
    fatal: bool = False
    exit_code: int = 0


@dataclass(frozen=True)
class Cue:
    """What the speaker is being shown, for a display that follows the protocol.

    ``phase`` is 'prompt' (the prompt appeared), 'count-in' (``count`` beats still to come
    before the take starts), 'recording' (from ``start_ns``, host monotonic ns, for
    ``beats`` beats), 'done' or 'aborted' (``reason``).
    """

    phase: str
    prompt: str
    number: int  # take n of ...
    total: int  # ... N plan entries
    take_id: str
    kind: str
    item: str
    repetition: int
    supersedes: str | None = None
    count: int = 0
    beats: int = 0
    start_ns: int = 0
    reason: str = ""


class Session(Protocol):
    """What the take protocol needs from the daemon."""

    tempo_spm: int

    def next_beat(self, timeout_s: float) -> Beat | None: ...
    def drain_beats(self) -> None: ...
    def problem(self) -> Problem | None: ...
    def devices_ready(self) -> bool: ...
    def begin_take(self, take: TakeStart) -> None: ...
    def end_take(
        self,
        take_id: str,
        status: str,
        end_ns: int,
        reason: str = "",
        beats: TakeBeats | None = None,
    ) -> None: ...
    def frames_through(self, host_ns: int, timeout_s: float) -> None: ...
    def progress(self, done: int, total: int, current: str, state: str) -> None: ...
    def say(self, text: str) -> None: ...

    # optional: ``cue(self, cue: Cue) -> None`` (see :class:`Cue`)


class Operator:
    """Operator commands from a text stream (one per line), read on a daemon thread, and
    from :meth:`push` (any thread).

    End of input counts as ``quit`` when the protocol waits for an answer. ``stream`` None:
    commands come only through :meth:`push`.
    """

    def __init__(self, stream):
        self._q: queue.Queue[str] = queue.Queue()
        if stream is not None:
            self._thread = threading.Thread(
                target=self._read, args=(stream,), name="operator", daemon=True
            )
            self._thread.start()

    def push(self, command: str) -> None:
        """Give a command by name, as a typed key would: one of :data:`ACTIONS`."""
        if command not in ACTIONS:
            raise ValueError(f"unknown operator command {command!r}: one of {', '.join(ACTIONS)}")
        self._q.put(command)

    def _read(self, stream) -> None:
        try:
            for line in stream:
                word = line.strip().lower()[:1]
                self._q.put(COMMANDS.get(word, "unknown:" + line.strip()))
        except (OSError, ValueError):
            pass
        self._q.put("eof")

    def get(self, timeout_s: float) -> str | None:
        try:
            return self._q.get(timeout=timeout_s)
        except queue.Empty:
            return None


@dataclass
class _Take:
    kind: str
    item: str
    repetition: int
    status: str
    take_id: str


def required_beats(kind: str, sequence: tuple[str, ...], beats: int, is_vowel) -> set[int]:
    """The beats of a take (0 = its start, ``beats`` = its end) whose loss makes it
    incomplete: the end, and those the prompt's visemes are mapped to: a VCV's consonants on
    beats 1 and 2 (its vowels around them), a word's syllables one a beat from beat 1 (as
    many as its vowels), nothing for a static viseme (held through the take).
    ``is_vowel(viseme)``: whether a viseme is a vowel (the corpus)."""
    if kind == "vcv":
        prompted = {1, 2}
    elif kind == "word":
        prompted = set(range(1, 1 + sum(bool(is_vowel(v)) for v in sequence)))
    else:
        prompted = set()
    return {b for b in prompted if b < beats} | {beats}


def _numbers(seen: list[Beat], end_n: int | None = None) -> TakeBeats:
    """The take's beat numbers: from its start beat to ``end_n`` (default: the last seen),
    with those in between that never arrived."""
    first = seen[0].n
    last = seen[-1].n if end_n is None else min(end_n, seen[-1].n)
    got = {b.n for b in seen}
    missing = tuple(n for n in range(first, last + 1) if n not in got)
    return TakeBeats(first, last if end_n is None else end_n, missing)


class TakeProtocol:
    """Runs the plan on a :class:`Session` (see the module docstring)."""

    def __init__(
        self,
        session: Session,
        config: TakeConfig,
        operator: Operator | None,
        no_prompt: bool = False,
        is_vowel=None,
    ):
        """``is_vowel(viseme)``: the corpus's vowels, for the beats a word's syllables need
        (:func:`required_beats`; None: every viseme counts as a vowel, the strictest)."""
        self.s, self.cfg, self.operator, self.no_prompt = session, config, operator, no_prompt
        self.is_vowel = is_vowel or (lambda v: True)
        self.period_s = 60.0 / session.tempo_spm
        self._cue_to = getattr(session, "cue", None)

    def _cue(self, phase: str, base: Cue, **fields) -> None:
        if self._cue_to is not None:
            self._cue_to(replace(base, phase=phase, **fields))

    # --- waiting primitives ----------------------------------------------------------------
    def _check(self) -> None:
        p = self.s.problem()
        if p is not None:
            raise Stop(p.reason, p.exit_code) if p.fatal else Abort(p.reason)

    def _check_fatal(self) -> None:
        p = self.s.problem()
        if p is not None and p.fatal:
            raise Stop(p.reason, p.exit_code)

    def _beat(self) -> Beat:
        limit = time.monotonic() + self.cfg.beat_timeout_beats * self.period_s + 0.5
        while True:
            self._check()
            beat = self.s.next_beat(0.05)
            if beat is not None and beat.host_ns >= 0:
                return beat
            if time.monotonic() > limit:
                raise Abort(f"no metronome beat for {self.cfg.beat_timeout_beats:g} beats")

    def _wait_ready(self) -> None:
        said = False
        while True:
            self._check_fatal()
            p = self.s.problem()
            if p is None and self.s.devices_ready():
                return
            if not said:
                self.s.say(
                    f"waiting for devices: {p.reason if p else 'metronome clock not locked'}"
                )
                said = True
            time.sleep(0.1)

    def _answer(self) -> str:
        """The operator's decision after a take ('next' without an operator)."""
        if self.operator is None:
            return "next"
        if self.no_prompt:
            return self.operator.get(0) or "next"
        self.s.say("  [Enter] next  r redo  s skip next  p pause  q quit")
        while True:
            self._check_fatal()
            cmd = self.operator.get(0.1)
            if cmd is None:
                continue
            if cmd == "eof":
                return "quit"
            if cmd.startswith("unknown:"):
                self.s.say(f"  unknown command {cmd[8:]!r}: Enter, r, s, p or q")
                continue
            return cmd

    # --- one take --------------------------------------------------------------------------
    def _record(
        self, entry: PlanEntry, take_id: str, supersedes: str | None, number: int, total: int
    ) -> tuple[str, str]:
        redo = f", redo of {supersedes}" if supersedes else ""
        self.s.say(
            f"take {number}/{total}: say '{entry.prompt}'   ({entry.kind} {entry.item}, "
            f"repetition {entry.repetition}, {entry.speed_spm} spm{redo})"
        )
        cue = Cue(
            "prompt",
            entry.prompt,
            number,
            total,
            take_id,
            entry.kind,
            entry.item,
            entry.repetition,
            supersedes,
            count=self.cfg.count_in_beats,
            beats=self.cfg.beats_for(entry.kind),
        )
        self._cue("prompt", cue)
        self.s.drain_beats()
        beat = self._beat()
        start_n = beat.n + self.cfg.count_in_beats
        while beat.n < start_n:
            k = start_n - beat.n
            self.s.say(f"  {k}...")
            self._cue("count-in", cue, count=k)
            following = self._beat()
            if following.run != beat.run:  # the device numbers from 0 again: count anew
                start_n = following.n + self.cfg.count_in_beats
            beat = following
        start = beat
        self.s.begin_take(
            TakeStart(
                take_id,
                entry.prompt,
                entry.item,
                entry.repetition,
                float(entry.speed_spm),
                entry.kind,
                entry.sequence,
                int(start.host_ns),
                supersedes,
            )
        )
        self.s.progress(number - 1, total, f"recording {take_id}", "recording")
        self.s.say("  recording")
        cue = replace(cue, count=0, start_ns=int(start.host_ns))
        self._cue("recording", cue)
        end_n = start.n + self.cfg.beats_for(entry.kind)
        seen = [start]
        try:
            while seen[-1].n < end_n:
                beat = self._beat()
                if beat.run != start.run:
                    raise Abort(
                        f"the metronome restarted its beat numbers mid-take (beat {beat.n} of "
                        "a new START)"
                    )
                seen.append(beat)
            self.s.frames_through(int(seen[-1].host_ns), timeout_s=3.0)
        except Abort as exc:
            self.s.end_take(take_id, "aborted", time.monotonic_ns(), str(exc), _numbers(seen))
            self.s.say(f"  take aborted: {exc}")
            self._cue("aborted", cue, reason=str(exc))
            return "aborted", str(exc)
        except Stop as exc:
            self.s.end_take(take_id, "aborted", time.monotonic_ns(), exc.reason, _numbers(seen))
            self.s.say(f"  take aborted: {exc.reason}")
            self._cue("aborted", cue, reason=exc.reason)
            raise
        numbers = _numbers(seen, end_n)
        last = seen[-1]
        beats = self.cfg.beats_for(entry.kind)
        required = required_beats(entry.kind, entry.sequence, beats, self.is_vowel)
        lost = sorted(n - start.n for n in numbers.missing if n - start.n in required)
        if lost:
            end_ns = last.host_ns
            if last.n != end_n:  # the end beat was lost: interpolate to its time
                before = seen[-2]
                end_ns = before.host_ns + (last.host_ns - before.host_ns) * (end_n - before.n) // (
                    last.n - before.n
                )
            which = ", ".join(
                "the last" if k == beats else f"beat {k} of the take (prompted)" for k in lost
            )
            reason = (
                f"beat(s) {' '.join(str(start.n + k) for k in lost)} ({which}) lost on the "
                "serial line; recording the item again"
            )
            self.s.end_take(take_id, "aborted", int(end_ns), reason, numbers)
            self.s.say(f"  take aborted: {reason}")
            self._cue("aborted", cue, reason=reason)
            return "aborted", reason
        self.s.end_take(take_id, "complete", int(last.host_ns), "", numbers)
        gaps = f", {len(numbers.missing)} beat(s) missing" if numbers.missing else ""
        self.s.say(f"  done ({take_id}{gaps})")
        self._cue("done", cue)
        return "complete", ""

    # --- the plan --------------------------------------------------------------------------
    def run(self, plan: list[PlanEntry], existing) -> str:
        """Record what of ``plan`` is missing given the ``existing`` takes.

        Returns
        -------
        str
            'finished' (nothing missing) or 'quit'. Raises :class:`Stop` on a fatal condition.
        """
        takes = [_Take(t.kind, t.item, int(t.repetition), t.status, t.take_id) for t in existing]
        todo = remaining(plan, takes)
        total = len(plan)
        done = total - len(todo)
        redo = False
        self.s.progress(done, total, "", "ready")
        while todo:
            entry = todo[0]
            try:
                self._wait_ready()
                n, last_complete = attempts(entry, takes)
                supersedes = last_complete if redo else None
                take_id = entry.take_id(n + 1)
                status, _ = self._record(entry, take_id, supersedes, done + 1, total)
            except Abort as exc:  # before the take began: nothing written
                self.s.say(f"  not started: {exc}")
                continue
            takes.append(_Take(entry.kind, entry.item, entry.repetition, status, take_id))
            if status != "complete":
                continue  # the devices failed: same item again once back
            if supersedes:
                for t in takes:
                    if t.take_id == supersedes:
                        t.status = "superseded"
            elif not redo:
                done += 1
            self.s.progress(done, total, "", "between takes")
            cmd = self._answer()
            redo = cmd == "redo"
            if redo:
                continue
            todo.pop(0)
            if cmd == "skip" and todo:
                skipped = todo.pop(0)
                self.s.say(
                    f"  skipped {skipped.kind} {skipped.item} repetition {skipped.repetition}"
                )
                log.info(
                    "event=take-skipped item=%s repetition=%d", skipped.item, skipped.repetition
                )
            elif cmd == "pause":
                self.s.progress(done, total, "", "paused")
                self.s.say("  paused: press Enter to go on")
                while self._pause_wait() is None:
                    pass
            elif cmd == "quit":
                return "quit"
        return "finished"

    def _pause_wait(self) -> str | None:
        self._check_fatal()
        return self.operator.get(0.1) if self.operator else "next"

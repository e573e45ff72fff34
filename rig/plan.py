"""The corpus plan of a recording session: which takes to record, in which order.

A plan is a list of :class:`PlanEntry` (kind, item, repetition) built from the corpus tables
(``visemecap.corpus``): the VCV items x repetitions for a speed, the static visemes, the
evaluation words. The order is fixed (repetition-major, so repetitions of one item are spread
through the session) or a seeded shuffle. Resuming a session runs :func:`remaining`: the
entries that have no ``complete`` take yet (aborted, superseded-only and skipped ones come
back; a redo that completed counts).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from visemecap.errors import InputError

PLAN_KINDS = ("vcv", "static", "words", "all")


@dataclass(frozen=True)
class PlanEntry:
    """One take to record.

    ``kind`` is 'vcv', 'static' or 'word'; ``item`` the corpus name (``aNa``, ``B``,
    ``JiBeKiRoNa``); ``prompt`` what the speaker is shown (``taNat``); ``sequence`` the
    visemes of the take; ``repetition`` counts from 1; ``speed_spm`` syllables per minute.
    """

    kind: str
    item: str
    prompt: str
    sequence: tuple[str, ...]
    repetition: int
    speed_spm: int

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.kind, self.item, self.repetition)

    def take_id(self, attempt: int) -> str:
        """Session-unique take id, e.g. ``vcv-aNa-r03-a2`` (attempt counts from 1)."""
        return f"{self.kind}-{self.item}-r{self.repetition:02d}-a{attempt}"


def _static_prompt(v) -> str:
    if v.kind == "neutral":
        return "rest (lips closed, relaxed)"
    example = v.phonemes[0].example if v.phonemes else ""
    return f"hold {v.name}" + (f" (as in '{example}')" if example else "")


def build_plan(
    corpus,
    what: str = "vcv",
    speed_spm: int = 100,
    reps: int | None = None,
    items: int | None = None,
    order: str = "fixed",
    seed: int = 0,
) -> list[PlanEntry]:
    """Build a session plan.

    Parameters
    ----------
    corpus : visemecap.corpus.Corpus
    what : {"vcv", "static", "words", "all"}
    speed_spm : int
        Syllables per minute (the metronome tempo).
    reps : int, optional
        Repetitions of every item (default: the corpus's ``repetitions`` for VCV,
        ``word_repetitions`` for words, 1 for static visemes).
    items : int, optional
        Use only the first N items of each kind (short sessions, tests).
    order : {"fixed", "shuffle"}
    seed : int
        Seed of the shuffle.
    """
    if what not in PLAN_KINDS:
        raise InputError(f"plan {what!r}: use one of {', '.join(PLAN_KINDS)}")
    if order not in ("fixed", "shuffle"):
        raise InputError(f"plan order {order!r}: use 'fixed' or 'shuffle'")
    for name, value in (("reps", reps), ("items", items)):
        if value is not None and value < 1:
            raise InputError(f"--{name} must be at least 1, got {value}")
    kinds = ("vcv", "static", "words") if what == "all" else (what,)
    groups: list[tuple[str, list[tuple[str, str, tuple[str, ...]]], int]] = []
    for kind in kinds:
        if kind == "vcv":
            its = [(i.name, i.prompt, tuple(i.sequence)) for i in corpus.vcv_items]
            n = corpus.repetitions
            groups.append(("vcv", its, n))
        elif kind == "static":
            its = [(v.name, _static_prompt(v), (v.name,)) for v in corpus.visemes.values()]
            groups.append(("static", its, 1))
        else:
            its = [(w.text, w.text, tuple(w.sequence)) for w in corpus.words]
            groups.append(("word", its, corpus.word_repetitions))
    plan: list[PlanEntry] = []
    for kind, its, n in groups:
        its = its[:items] if items else its
        for rep in range(1, (reps or n) + 1):
            plan.extend(
                PlanEntry(kind, name, prompt, seq, rep, int(speed_spm)) for name, prompt, seq in its
            )
    if order == "shuffle":
        perm = np.random.default_rng(seed).permutation(len(plan))
        plan = [plan[i] for i in perm]
    return plan


def remaining(plan: Iterable[PlanEntry], takes: Iterable) -> list[PlanEntry]:
    """The plan entries without a complete take (``takes``: records with ``kind``, ``item``,
    ``repetition`` and effective ``status``, e.g. ``RawSession.takes``)."""
    done = {(t.kind, t.item, int(t.repetition)) for t in takes if t.status == "complete"}
    return [e for e in plan if e.key not in done]


def attempts(entry: PlanEntry, takes: Iterable) -> tuple[int, str | None]:
    """How many takes of an entry exist, and the id of its latest complete one (or None)."""
    mine = [t for t in takes if (t.kind, t.item, int(t.repetition)) == entry.key]
    complete = [t for t in mine if t.status == "complete"]
    return len(mine), (complete[-1].take_id if complete else None)

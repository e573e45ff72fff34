"""Evaluations beyond the paper, each switched on by a flag of ``toolkit evaluate``.

* **Leave-one-repetition-out** (``--crossval``): the paper evaluates in sample — the library
  that synthesises a take was extracted from that take too, which favours the most refined
  types (a Type 3 cell is the mean of only 10 executions, one of them the take itself). Here,
  for each repetition r, the library is extracted again (``toolkit.extraction.extract_library``,
  same labels) from the static takes and the VCV takes of every *other* repetition, and
  synthesises the takes of repetition r. The speaker's gamma stays the session's (a percentile
  over all 1440 curves, which one repetition barely moves).
* **Cross-speaker** (``--cross-speaker``): the library (and gamma) of one speaker synthesises the
  recordings of another speaker at the same speed (the paper's last line of future work).
* **Per PC** (``--pcs all``): every result and statistic for each of the 7 PCs, not only PC1.
"""

from __future__ import annotations

from visemecap.toolkit.extraction.library import extract_library

from .inputs import Session


def loro_libraries(session: Session):
    """(repetition, library without it, takes of that repetition) for every VCV repetition."""
    static = session.of_kind("static")
    vcv = session.of_kind("vcv")
    out = []
    for r in sorted({t.repetition for t in vcv}):
        train = static + [t for t in vcv if t.repetition != r]
        test = [t for t in vcv if t.repetition == r]
        lib = extract_library(
            train,
            session.speaker,
            session.speed_spm,
            min_count=session.library.min_count,
        )
        out.append((r, lib, test))
    return out


def cross_speaker_pairs(sessions: list[Session]) -> list[tuple[Session, Session]]:
    """(recordings, library) pairs: every session with every other speaker's at its speed."""
    return [
        (rec, lib)
        for rec in sessions
        for lib in sessions
        if lib is not rec
        and lib.speaker != rec.speaker
        and abs(lib.speed_spm - rec.speed_spm) < 1e-9
    ]

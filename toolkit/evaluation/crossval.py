"""Evaluations beyond the paper, each switched on by a flag of ``toolkit evaluate``.

* **Leave-one-repetition-out** (``--crossval``): the paper evaluates in sample — the library
  that synthesises a take was extracted from that take too, which favours the most refined
  types (a Type 3 cell is the mean of only the item's executions, one of them the take
  itself). Here, for each repetition r, the library is extracted again
  (``toolkit.extraction.extract_library``, same labels) from the static takes and the VCV takes
  of every *other* repetition, and synthesises the takes of repetition r. The speaker's gamma
  stays the session's (a percentile over all its curves, which one repetition barely moves).
* **Leave-contexts-out** (``--loco``): the VCV items (contexts) are dealt round-robin into
  :data:`LOCO_FOLDS` folds; for each fold the library is extracted again from the static takes
  and the VCV takes of every *other* item, and synthesises the fold's takes. A left-out item has
  no Type 3 or Type 4 cells of its own, so its cells fall back to the next coarser data: each
  Type 3 cell (centre and range) is the item position's Type 2 cell (Type 1 or the static Type 0
  where the viseme is in no training item), each Type 4 cell (lambda of
  a segment) the mean of the training items' cells at that segment with the same two visemes
  (the word rule for an unknown vowel), or of every training item's at that segment where no
  item shares them. Type 1 and 2 cells are extracted without the fold's items too. (One
  library per item would cost 144 extractions; with folds every item is still out of its
  library.) A viseme whose items are all in the fold has no Type 1 or 2 cell either: those
  come from its static Type 0 cell.
* **Cross-speaker** (``--cross-speaker``): the library (and gamma) of one speaker synthesises the
  recordings of another speaker at the same speed (the paper's last line of future work).
* **Cross-speed** (``--cross-speed``): the library (and gamma) of a speaker at one speed
  synthesises that speaker's recordings at another speed (the targets are the library's; only
  the instants are the recording's).
* **Per PC** (``--pcs all``): every result and statistic for each of the 7 PCs, not only PC1.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from visemecap.corpus import load_corpus
from visemecap.errors import InputError
from visemecap.toolkit.extraction.library import (
    POSITIONS,
    SEGMENTS,
    AccelCell,
    VisemeLibrary,
    extract_library,
)

from .inputs import Session

#: folds of the leave-contexts-out evaluation (VCV items dealt round-robin)
LOCO_FOLDS = 4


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


def loco_libraries(session: Session, folds: int = LOCO_FOLDS):
    """(fold, library without the fold's items (their cells from coarser data), the fold's
    VCV takes, the training takes) for every fold; see the module docstring."""
    static = session.of_kind("static")
    vcv = session.of_kind("vcv")
    items = sorted({t.item for t in vcv})
    out = []
    for f in range(min(folds, len(items))):
        left_out = set(items[f::folds])
        train = [t for t in vcv if t.item not in left_out]
        test = [t for t in vcv if t.item in left_out]
        lib = extract_library(
            static + train,
            session.speaker,
            session.speed_spm,
            min_count=session.library.min_count,
        )
        sequences = {t.item: t.sequence for t in test}
        out.append((f, with_coarser_cells(lib, sequences), test, train))
    return out


def with_coarser_cells(library: VisemeLibrary, sequences: dict) -> VisemeLibrary:
    """A copy of ``library`` with Type 3 and Type 4 cells for the VCV items ``sequences``
    (item -> its 5 visemes t V1 C V2 t) it has no data of: Type 3 from the position's Type 2
    cell (:func:`_coarser_cell`), Type 4 from the mean of the training items' cells at the
    segment that have the same two visemes there (else of every training item's at that
    segment)."""
    cells = {t: dict(c) for t, c in library.cells.items()}
    t3, t4 = cells.setdefault("type3", {}), cells.setdefault("type4", {})
    trained: dict = {}  # segment -> [(item, cell)] of the training items
    for key, cell in library.cells.get("type4", {}).items():
        item, seg = key.split(":")
        trained.setdefault(seg, []).append((item, cell))
    train_seqs = {it.name: it.sequence for it in load_corpus().vcv_items}
    for item, seq in sequences.items():
        for i, pos in enumerate(POSITIONS):
            _fill_pooled(cells, seq[i], pos)
            if f"{item}:{pos}" not in t3:
                t3[f"{item}:{pos}"] = _coarser_cell(cells, seq[i], pos)
        for s, seg in enumerate(SEGMENTS):
            if f"{item}:{seg}" in t4:
                continue
            pool = trained.get(seg, [])
            same = [c for it, c in pool if train_seqs.get(it, ())[s : s + 2] == seq[s : s + 2]]
            chosen = same or [c for _it, c in pool]
            if chosen:
                t4[f"{item}:{seg}"] = AccelCell(
                    np.mean([c.lower for c in chosen], axis=0),
                    np.mean([c.upper for c in chosen], axis=0),
                    int(sum(c.count for c in chosen)),
                )
    return replace(library, cells=cells)


def _fill_pooled(cells: dict, viseme: str, pos: str) -> None:
    """A viseme in no training item (all its items in the fold) has no Type 1 or 2 cell
    either: Type 1 from its static cell, Type 2 from Type 1, as the coarser data."""
    carrier = pos in ("t1", "t2")
    key1 = "carrier" if carrier else viseme
    key2 = f"carrier:{pos}" if carrier else (f"{viseme}:{pos}" if pos in ("V1", "V2") else viseme)
    t1, t2 = cells.setdefault("type1", {}), cells.setdefault("type2", {})
    if key1 not in t1 and viseme in cells.get("type0", {}):
        t1[key1] = cells["type0"][viseme]
    if key2 not in t2 and key1 in t1:
        t2[key2] = t1[key1]


def _coarser_cell(cells: dict, viseme: str, pos: str):
    """The finest pooled cell of ``viseme`` at VCV position ``pos``: Type 2, else Type 1 (the
    viseme may be in no training item at all), else its static Type 0 cell."""
    carrier = pos in ("t1", "t2")
    for t, key in (
        ("type2", f"carrier:{pos}" if carrier else f"{viseme}:{pos}"),
        ("type2", viseme),
        ("type1", "carrier" if carrier else viseme),
        ("type0", viseme),
    ):
        if key in cells.get(t, {}):
            return cells[t][key]
    raise InputError(f"no cell of {viseme} in the library, not even a static one")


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


def cross_speed_pairs(sessions: list[Session]) -> list[tuple[Session, Session]]:
    """(recordings, library) pairs: every session with the same speaker's at every other speed."""
    return [
        (rec, lib)
        for rec in sessions
        for lib in sessions
        if lib is not rec
        and lib.speaker == rec.speaker
        and abs(lib.speed_spm - rec.speed_spm) > 1e-9
    ]

"""Centres, ranges and local acceleration bounds for any viseme sequence (paper Section 5).

Signature (used by ``toolkit synth --library`` and the evaluation)::

    targets_for_sequence(sequence, library, viseme_type, range_type, speed_spm,
                         enhanced=False, *, context="auto", corpus=None) -> SequenceTargets

* ``sequence``: viseme names, e.g. ``("D","a","N","a","D")`` (a VCV take with its carriers),
  ``("J","i","B","e","K","i","R","o","N","a")`` (a word), or notation text ``"oCHiRo"``.
* ``library``: a :class:`~toolkit.extraction.library.VisemeLibrary` (or a list of them: the
  one at ``speed_spm`` is used).
* ``viseme_type`` (where the centres come from): ``"static"`` (Type 0), ``"coarticulated1"``,
  ``"coarticulated2"``, ``"coarticulated3"`` (Types 1–3; ``"type0"``..``"type3"`` also accepted).
* ``range_type``: ``"none"``, ``"type1"``, ``"type2"``, ``"type3"``. With ``"none"`` the
  range is degenerate (``lower = upper = centre``): the experiments without ranges do not use it.
* ``speed_spm``: must be the library's speed (InputError otherwise).
* ``enhanced``: also return the local acceleration bounds of each segment (Type 4 data).
* ``context``: ``"vcv"`` uses the VCV item's own cells (carrier, V1, C, V2, carrier);
  ``"word"`` applies the word rules; ``"auto"`` picks ``"vcv"`` for a sequence of the form
  carrier-vowel-consonant-vowel-carrier and ``"word"`` otherwise.

Returns a :class:`SequenceTargets`: per viseme ``centre``, ``lower``, ``upper`` (n, 7), the
``count`` backing each (the smallest count of the cells averaged), ``low_count`` flags and the
``rules`` applied; per segment (n-1) ``accel_lower``, ``accel_upper`` (signed, units/s²) and
``accel_bound`` (lambda = max magnitude), or None when not ``enhanced``.

Word rules (the paper's, for a vowel V; "the vowel given the vowel before C1" is V's cell as
the second vowel of the item (v_b, C1, V), "given the vowel after C2" its cell as the first
vowel of (V, C2, v_a)):

* Type 1: the vowel's (or consonant's) single cell.
* Type 2, consonants: the consonant's cell. Vowels: between consonants, the average of the
  vowel-after-a-consonant cell (``V:V2``) and the vowel-before-a-consonant cell (``V:V1``);
  starting the word, ``V:V1``; ending it, ``V:V2``.
* Type 3, vowels: between consonants, the average of (V given v_b before C1) and (V given v_a
  after C2); when C1 is the word's first letter, the first term is the average over every
  vowel v_b; when C2 is the last letter, the second term is the average over every v_a;
  starting the word, (V given v_a after C2); ending it, (V given v_b before C1).
* Type 3, consonants (not spelled out in the paper; by analogy): the cell of (v_b, C, v_a),
  averaged over every vowel on a side that has no vowel (word start or end, cluster).
* Acceleration ("calculated in a similar way"): the segment V→C is the ``V1-C`` segment of
  (V, C, v_a), the segment C→V the ``C-V2`` segment of (v_b, C, V), averaging over every vowel
  where v_a / v_b is missing; a consonant-consonant segment has no VCV data and is left free
  (bound = inf). Averages are of the signed lower and upper values; the bound follows from them.

Extensions beyond the paper, each named in ``rules``: a consonant preceded or followed by a
consonant is treated like one at the word edge; a vowel next to a vowel has no data in the
corpus and raises InputError.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from visemecap.corpus import Corpus, load_corpus, parse_viseme_notation
from visemecap.errors import InputError

from .library import N_PCS, POSITIONS, SEGMENTS, VisemeLibrary

_VISEME_TYPES = {
    "static": 0,
    "type0": 0,
    "coarticulated1": 1,
    "type1": 1,
    "coarticulated2": 2,
    "type2": 2,
    "coarticulated3": 3,
    "type3": 3,
}
_RANGE_TYPES = {"none": None, "type1": 1, "type2": 2, "type3": 3}


@dataclass(frozen=True)
class SequenceTargets:
    """Targets of one viseme sequence. Arrays: ``centre``, ``lower``, ``upper`` (n, 7);
    ``count`` (n,) int; ``low_count`` (n,) bool; ``rules`` n strings; ``accel_lower``,
    ``accel_upper``, ``accel_bound`` (n-1, 7) PC units/s² or None; ``accel_rules`` n-1 strings."""

    visemes: tuple[str, ...]
    context: str
    centre: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    count: np.ndarray
    low_count: np.ndarray
    rules: tuple[str, ...]
    accel_lower: np.ndarray | None = None
    accel_upper: np.ndarray | None = None
    accel_bound: np.ndarray | None = None
    accel_rules: tuple[str, ...] | None = None

    def to_targets(
        self,
        times_s,
        pcs: Sequence[int] | slice | None = None,
        start_s: float | None = None,
        end_s: float | None = None,
    ):
        """The synthesis input (:class:`toolkit.synthesis.model.Targets`) at instants
        ``times_s`` (n,) for the PCs ``pcs`` (default all 7, e.g. ``[0]`` for PC 1)."""
        from visemecap.toolkit.synthesis.model import Targets

        sel = slice(None) if pcs is None else pcs
        return Targets(
            times_s=np.asarray(times_s, float),
            centre=self.centre[:, sel],
            lower=self.lower[:, sel],
            upper=self.upper[:, sel],
            accel_bounds=None if self.accel_bound is None else self.accel_bound[:, sel],
            start_s=start_s,
            end_s=end_s,
            labels=self.visemes,
        )


class _Mix:
    """A weighted average of cells (centre/lower/upper or accel lower/upper), with min count."""

    def __init__(self, parts: list[tuple[float, object]], rule: str):
        self.parts = parts
        self.rule = rule

    def values(self, attr: str) -> np.ndarray:
        return sum(w * np.asarray(getattr(c, attr), float) for w, c in self.parts)

    @property
    def count(self) -> int:
        return min(c.count for _, c in self.parts)


def _mean_of(cells: list, weight: float = 1.0) -> list[tuple[float, object]]:
    return [(weight / len(cells), c) for c in cells]


def _select_library(library, speed_spm) -> VisemeLibrary:
    libs = [library] if isinstance(library, VisemeLibrary) else list(library)
    for lib in libs:
        if not isinstance(lib, VisemeLibrary):
            raise InputError(f"expected a VisemeLibrary, got {type(lib).__name__}")
        if abs(lib.speed_spm - float(speed_spm)) < 1e-9:
            return lib
    have = ", ".join(f"{lib.speaker} {lib.speed_spm:g} spm" for lib in libs)
    raise InputError(
        f"no viseme library at {float(speed_spm):g} spm (have: {have}); extract "
        f"one from a session recorded at that speed"
    )


class _Rules:
    def __init__(self, seq: tuple[str, ...], lib: VisemeLibrary, corpus: Corpus, context: str):
        self.seq, self.lib, self.corpus, self.context = seq, lib, corpus, context
        self.n = len(seq)

    def vowel(self, i: int) -> bool:
        return 0 <= i < self.n and self.corpus.visemes[self.seq[i]].is_vowel

    def consonant(self, i: int) -> bool:
        return 0 <= i < self.n and self.corpus.visemes[self.seq[i]].kind == "consonant"

    def item(self) -> str:
        return "".join(self.seq[1:4])

    def check_word(self):
        for i, v in enumerate(self.seq):
            kind = self.corpus.visemes[v].kind
            if kind == "neutral":
                raise InputError(
                    f"viseme {i + 1} of {' '.join(self.seq)} is NEUTRAL (silence): "
                    f"targets are for speech visemes only"
                )
            if kind == "vowel" and (self.vowel(i - 1) or self.vowel(i + 1)):
                j = i + 1 if self.vowel(i + 1) else i - 1
                a, b = sorted((i, j))
                raise InputError(
                    f"visemes {a + 1}-{b + 1} of {' '.join(self.seq)} are two vowels in a row "
                    f"({self.seq[a]}{self.seq[b]}): the VCV corpus has no data for a vowel next to "
                    f"a vowel, and the paper gives no rule for it"
                )
        if self.n == 1:
            raise InputError(
                f"a single viseme ({self.seq[0]}) has no context: the word rules "
                f"need at least a vowel and a consonant"
            )

    # -- centres and ranges -------------------------------------------------------------
    def cell(self, i: int, level: int) -> _Mix:
        lib, v = self.lib, self.seq[i]
        if level == 0:
            return _Mix([(1.0, lib.cell("type0", v))], "type0: static")
        if self.context == "vcv":
            pos = POSITIONS[i]
            carrier = pos in ("t1", "t2")
            if level == 1:
                key = "carrier" if carrier else v
            elif level == 2:
                key = f"carrier:{pos}" if carrier else (f"{v}:{pos}" if self.vowel(i) else v)
            else:
                key = f"{self.item()}:{pos}"
            return _Mix([(1.0, lib.cell(f"type{level}", key))], f"type{level}: vcv {key}")
        if level == 1:
            return _Mix([(1.0, lib.cell("type1", v))], "type1")
        if level == 2:
            if not self.vowel(i):
                return _Mix([(1.0, lib.cell("type2", v))], "type2: consonant")
            after, before = self.consonant(i - 1), self.consonant(i + 1)
            if after and before:
                return _Mix(
                    [(0.5, lib.cell("type2", f"{v}:V2")), (0.5, lib.cell("type2", f"{v}:V1"))],
                    "type2: vowel between consonants (mean of V2 and V1 cells)",
                )
            if before:
                return _Mix(
                    [(1.0, lib.cell("type2", f"{v}:V1"))], "type2: vowel starts the word (V1)"
                )
            return _Mix([(1.0, lib.cell("type2", f"{v}:V2"))], "type2: vowel ends the word (V2)")
        return self._type3(i)

    def _vowels_or_all(self, i: int) -> tuple[list[str], bool]:
        if self.vowel(i):
            return [self.seq[i]], True
        return list(self.corpus.vowels), False

    def _t3(self, v1: str, c: str, v2: str, pos: str):
        return self.lib.cell("type3", f"{v1}{c}{v2}:{pos}")

    def _type3(self, i: int) -> _Mix:
        v = self.seq[i]
        if not self.vowel(i):
            left, lk = self._vowels_or_all(i - 1)
            right, rk = self._vowels_or_all(i + 1)
            cells = [self._t3(a, v, b, "C") for a in left for b in right]
            how = {
                (True, True): "between vowels",
                (False, True): "no vowel before (mean over v_b)",
                (True, False): "no vowel after (mean over v_a)",
                (False, False): "no vowel on either side (mean over v_b, v_a)",
            }[(lk, rk)]
            return _Mix(_mean_of(cells), f"type3: consonant {how}")
        parts: list[tuple[float, object]] = []
        c1, c2 = self.consonant(i - 1), self.consonant(i + 1)
        weight = 0.5 if (c1 and c2) else 1.0
        words = []
        if c1:
            before, known = self._vowels_or_all(i - 2)
            parts += _mean_of([self._t3(b, self.seq[i - 1], v, "V2") for b in before], weight)
            words.append("given v_b" if known else "no vowel before C1: mean over v_b")
        if c2:
            after, known = self._vowels_or_all(i + 2)
            parts += _mean_of([self._t3(v, self.seq[i + 1], a, "V1") for a in after], weight)
            words.append("given v_a" if known else "no vowel after C2: mean over v_a")
        where = (
            "between consonants" if (c1 and c2) else ("ends the word" if c1 else "starts the word")
        )
        return _Mix(parts, f"type3: vowel {where} ({'; '.join(words)})")

    # -- acceleration -----------------------------------------------------------------------
    def accel(self, i: int) -> _Mix | None:
        """Segment i -> i+1, or None where there is no data (left free)."""
        if self.context == "vcv":
            key = f"{self.item()}:{SEGMENTS[i]}"
            return _Mix([(1.0, self.lib.cell("type4", key))], f"type4: vcv {key}")
        a, b = self.seq[i], self.seq[i + 1]
        if self.vowel(i) and self.consonant(i + 1):
            after, known = self._vowels_or_all(i + 2)
            cells = [self.lib.cell("type4", f"{a}{b}{x}:V1-C") for x in after]
            return _Mix(
                _mean_of(cells), "type4: V-C " + ("given v_a" if known else "mean over v_a")
            )
        if self.consonant(i) and self.vowel(i + 1):
            before, known = self._vowels_or_all(i - 1)
            cells = [self.lib.cell("type4", f"{x}{a}{b}:C-V2") for x in before]
            return _Mix(
                _mean_of(cells), "type4: C-V " + ("given v_b" if known else "mean over v_b")
            )
        return None


def targets_for_sequence(
    sequence,
    library,
    viseme_type: str,
    range_type: str,
    speed_spm: float,
    enhanced: bool = False,
    *,
    context: str = "auto",
    corpus: Corpus | None = None,
) -> SequenceTargets:
    """Per-viseme centres and ranges and per-segment acceleration bounds (see module doc).

    Raises
    ------
    InputError
        unknown type names, a library at another speed, a sequence with no rule (two vowels in
        a row, NEUTRAL), or a cell the library does not have.
    """
    corpus = corpus or load_corpus()
    seq = parse_viseme_notation(sequence, corpus) if isinstance(sequence, str) else tuple(sequence)
    if not seq:
        raise InputError("empty viseme sequence")
    for v in seq:
        if v not in corpus.visemes:
            raise InputError(
                f"'{v}' in {' '.join(map(str, seq))} is not a viseme of Table 2 "
                f"({', '.join(corpus.visemes)})"
            )
    if viseme_type not in _VISEME_TYPES:
        raise InputError(
            f"unknown viseme type {viseme_type!r}; use one of "
            f"static, coarticulated1, coarticulated2, coarticulated3"
        )
    if range_type not in _RANGE_TYPES:
        raise InputError(f"unknown range type {range_type!r}; use none, type1, type2 or type3")
    lib = _select_library(library, speed_spm)
    is_vcv = (
        len(seq) == 5
        and seq[0] == seq[4] == corpus.carrier
        and seq[1] in corpus.vowels
        and seq[3] in corpus.vowels
        and seq[2] in corpus.consonants
    )
    if context == "auto":
        context = "vcv" if is_vcv else "word"
    if context not in ("vcv", "word"):
        raise InputError(f"context must be 'auto', 'vcv' or 'word', got {context!r}")
    if context == "vcv" and not is_vcv:
        raise InputError(
            f"{' '.join(seq)} is not a VCV take (carrier, vowel, consonant, vowel, "
            f"carrier); use context='word'"
        )
    rules = _Rules(seq, lib, corpus, context)
    if context == "word":
        rules.check_word()

    level = _VISEME_TYPES[viseme_type]
    rlevel = _RANGE_TYPES[range_type]
    n = len(seq)
    centre = np.empty((n, N_PCS))
    lower = np.empty((n, N_PCS))
    upper = np.empty((n, N_PCS))
    count = np.empty(n, int)
    names = []
    for i in range(n):
        c = rules.cell(i, level)
        centre[i] = c.values("centre")
        cnt, text = c.count, c.rule
        if rlevel is None:
            lower[i] = upper[i] = centre[i]
        else:
            r = c if rlevel == level else rules.cell(i, rlevel)
            lower[i], upper[i] = r.values("lower"), r.values("upper")
            cnt = min(cnt, r.count)
            if r is not c:
                text = f"centre {c.rule}; range {r.rule}"
        count[i] = cnt
        names.append(text)

    acc_lo = acc_hi = acc_bound = None
    acc_rules = None
    if enhanced and n > 1:
        acc_lo = np.full((n - 1, N_PCS), -np.inf)
        acc_hi = np.full((n - 1, N_PCS), np.inf)
        acc_rules = []
        for i in range(n - 1):
            m = rules.accel(i)
            if m is None:
                acc_rules.append("free: no VCV data for a consonant-consonant segment")
                continue
            acc_lo[i], acc_hi[i] = m.values("lower"), m.values("upper")
            acc_rules.append(m.rule)
        acc_bound = np.maximum(np.abs(acc_lo), np.abs(acc_hi))
        acc_rules = tuple(acc_rules)
    return SequenceTargets(
        visemes=seq,
        context=context,
        centre=centre,
        lower=lower,
        upper=upper,
        count=count,
        low_count=count < lib.min_count,
        rules=tuple(names),
        accel_lower=acc_lo,
        accel_upper=acc_hi,
        accel_bound=acc_bound,
        accel_rules=acc_rules,
    )

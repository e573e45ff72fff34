"""The word evaluation (the paper's second evaluation, Table 6 words, Figure 4 and Table 7).

A word take is synthesised like a VCV take, but its centres, ranges and acceleration bounds come
from the paper's word rules (a vowel between consonants, at the start or the end of a word; see
:func:`toolkit.extraction.targets.targets_for_sequence` with ``context="word"``), because the
VCV corpus has no cell for a vowel between consonants. The words are not in the data the
library was extracted from, so this evaluation is out of sample.
"""

from __future__ import annotations

from visemecap.corpus import load_corpus
from visemecap.toolkit.extraction.library import LabelledTake

CONTEXT = "word"


def word_takes(takes: list[LabelledTake]) -> list[LabelledTake]:
    """The labelled word takes (kind "word"), in order."""
    return [t for t in takes if t.kind == "word"]


def table6_words() -> dict[str, tuple[str, ...]]:
    """Table 6: word text -> viseme sequence."""
    return {w.text: w.sequence for w in load_corpus().words}


def check_words(takes: list[LabelledTake]) -> dict[str, int]:
    """Count word takes per word; a word that is not in Table 6 is still evaluated (the rules
    apply to any consonant-vowel alternation) and counted under its own text."""
    counts: dict[str, int] = {}
    for t in takes:
        counts[t.item] = counts.get(t.item, 0) + 1
    return counts

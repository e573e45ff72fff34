"""The paper's tables as data: visemes (Table 2), the VCV corpus (Table 3), experiments
(Table 4) and evaluation words (Table 6), loaded from ``configs/`` and validated.

Each file's keys are declared once as tables (:mod:`visemecap.config_files`); a malformed
file raises :class:`visemecap.errors.ConfigError` naming the file, the key path and what is
allowed. Checks across files (every viseme named exists, of the right kind) follow the tables.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

from visemecap.config_files import Table, array, choice, flag, integer, invalid, load_toml, text
from visemecap.errors import ConfigError, InputError
from visemecap.paths import CONFIGS

VISEME_KINDS = ("neutral", "vowel", "consonant")
VISEME_TYPES = ("static", "coarticulated1", "coarticulated2", "coarticulated3")
RANGE_TYPES = ("none", "type1", "type2", "type3")
INTERPOLATIONS = ("spline", "constraints")


class Phoneme(Table):
    ipa: text("the phoneme in IPA (empty for silence)", min_length=0)
    example: text("an example word")


class Viseme(Table):
    """One Table 2 row (a ``[[viseme]]`` entry of ``visemes.toml``)."""

    name: text("viseme name: vowels lower case, consonants upper case")
    kind: choice(*VISEME_KINDS, doc="viseme kind")
    representative: text('IPA of the representative phoneme ("" for NEUTRAL)', min_length=0)
    phonemes: array(Phoneme, "the phonemes it stands for: {ipa, example} tables")

    def __post_init__(self):
        if self.kind == "vowel" and self.name != self.name.lower():
            invalid("name", "a lower-case name for a vowel", self.name)
        if self.kind == "consonant" and self.name != self.name.upper():
            invalid("name", "an upper-case name for a consonant", self.name)

    @property
    def is_vowel(self) -> bool:
        return self.kind == "vowel"


@dataclass(frozen=True)
class VcvItem:
    """One Table 3 cell for one consonant, e.g. ``aNa`` spoken as ``taNat``."""

    v1: str
    c: str
    v2: str
    carrier: str = "D"

    @property
    def name(self) -> str:
        return f"{self.v1}{self.c}{self.v2}"

    @property
    def prompt(self) -> str:
        # The carrier /t/ written as the letter the speaker reads.
        return f"t{self.v1}{self.c}{self.v2}t"

    @property
    def sequence(self) -> tuple[str, ...]:
        """Visemes in order: carrier, V1, C, V2, carrier."""
        return (self.carrier, self.v1, self.c, self.v2, self.carrier)


class Experiment(Table):
    """One Table 4 row (an ``experiment`` entry of ``experiments.toml``)."""

    number: integer(0, 999, "experiment number, 0, 1, 2, ... in order")
    viseme_type: choice(*VISEME_TYPES, doc="centres: static (Type 0) or coarticulated Types 1-3")
    range_type: choice(*RANGE_TYPES, doc="(min, max) ranges used")
    enhanced: flag("local acceleration limits from Type 4 data")
    interpolation: choice(*INTERPOLATIONS, doc="how the curve is made")

    @property
    def label(self) -> str:
        centres = "static" if self.viseme_type == "static" else f"coart. T{self.viseme_type[-1]}"
        prefix = "enh. " if self.enhanced else ""
        ranges = "no ranges" if self.range_type == "none" else f"ranges T{self.range_type[-1]}"
        return f"{self.number}: {prefix}{centres}, {ranges}, {self.interpolation}"


@dataclass(frozen=True)
class Word:
    number: int
    text: str
    sequence: tuple[str, ...]


@dataclass(frozen=True)
class Corpus:
    visemes: dict[str, Viseme]
    vowels: tuple[str, ...]
    consonants: tuple[str, ...]
    carrier: str
    repetitions: int
    speeds_spm: tuple[int, ...]
    experiments: tuple[Experiment, ...]
    words: tuple[Word, ...]
    word_repetitions: int

    @property
    def vcv_items(self) -> tuple[VcvItem, ...]:
        """All 144 items, consonant-major then Table 3 order (V1 rows, V2 columns)."""
        return tuple(
            VcvItem(v1, c, v2, self.carrier)
            for c in self.consonants
            for v1 in self.vowels
            for v2 in self.vowels
        )

    @property
    def static_visemes(self) -> tuple[str, ...]:
        """Visemes held once each in the static takes (every Table 2 viseme)."""
        return tuple(self.visemes)

    def item(self, name: str) -> VcvItem:
        seq = parse_viseme_notation(name, self)
        if (
            len(seq) != 3
            or seq[0] not in self.vowels
            or seq[2] not in self.vowels
            or seq[1] not in self.consonants
        ):
            raise InputError(
                f"'{name}' is not a VCV item (vowel, consonant viseme, vowel), e.g. 'aNa'"
            )
        return VcvItem(seq[0], seq[1], seq[2], self.carrier)

    def experiment(self, number: int) -> Experiment:
        for e in self.experiments:
            if e.number == number:
                return e
        raise InputError(
            f"no experiment {number}; Table 4 has experiments 0-{len(self.experiments) - 1}"
        )

    def segments_per_speaker(self) -> int:
        """VCV segments per speaker over both speeds (the paper's 2880)."""
        return len(self.vcv_items) * self.repetitions * len(self.speeds_spm)


def parse_viseme_notation(text: str, corpus: Corpus | None = None) -> tuple[str, ...]:
    """Split the paper's notation into visemes: consonant visemes upper case (``CH`` is one
    viseme), vowels lower case. ``"oCHiRo" -> ("o", "CH", "i", "R", "o")``.

    Raises
    ------
    InputError
        naming the character (and its position) that is not a viseme.
    """
    corpus = corpus or load_corpus()
    names = sorted(corpus.visemes, key=len, reverse=True)  # longest match first: CH before C
    out: list[str] = []
    i = 0
    while i < len(text):
        for name in names:
            if name != "NEUTRAL" and text.startswith(name, i):
                out.append(name)
                i += len(name)
                break
        else:
            raise InputError(
                f"cannot map '{text[i]}' at position {i + 1} of '{text}' to a viseme; the notation "
                f"uses {', '.join(n for n in corpus.visemes if n != 'NEUTRAL')} (vowels lower case, "
                f"consonant visemes upper case)"
            )
    if not out:
        raise InputError("empty viseme sequence")
    return tuple(out)


# --- loading and validation -------------------------------------------------------------


class VisemesFile(Table):
    """``configs/visemes.toml``: paper Table 2."""

    viseme: array(Viseme, "the visemes")
    schema: choice("visemecap.visemes/1", doc="file format") = "visemecap.visemes/1"

    def __post_init__(self):
        seen: set[str] = set()
        for n, v in enumerate(self.viseme):
            if v.name in seen:
                invalid(f"viseme[{n}].name", "a name not used before", v.name)
            seen.add(v.name)


class CorpusFile(Table):
    """``configs/corpus.toml``: paper Section 3 and Table 3."""

    vowels: array(text(), "vowel visemes: Table 3 rows and columns")
    consonants: array(text(), "consonant visemes of the VCV items")
    carrier: text("the carrier consonant viseme (the /t/ of t-V-C-V-t)")
    repetitions: integer(1, 1000, "repetitions of each item per speed")
    speeds_spm: array(integer(30, 600), "tempos, syllables per minute")
    schema: choice("visemecap.corpus/1", doc="file format") = "visemecap.corpus/1"


class WordEntry(Table):
    number: integer(0, 9999, "word number")
    text: text("the word in viseme notation")


class ExperimentsFile(Table):
    """``configs/experiments.toml``: paper Table 4."""

    experiment: array(Experiment, "the experiments")
    schema: choice("visemecap.experiments/1", doc="file format") = "visemecap.experiments/1"

    def __post_init__(self):
        numbers = [e.number for e in self.experiment]
        if numbers != list(range(len(numbers))):
            invalid("experiment[].number", "numbers 0, 1, 2, ... in order", numbers)


class WordsFile(Table):
    """``configs/words.toml``: paper Table 6."""

    repetitions: integer(1, 1000, "repetitions of each word")
    word: array(WordEntry, "the words")
    schema: choice("visemecap.words/1", doc="file format") = "visemecap.words/1"


def load_corpus(config_dir: Path | str | None = None) -> Corpus:
    """Load and validate the paper's tables from ``config_dir`` (default: ``configs/``)."""
    return _load_corpus_cached(str(Path(config_dir) if config_dir else CONFIGS))


@lru_cache(maxsize=4)
def _load_corpus_cached(config_dir: str) -> Corpus:
    root = Path(config_dir)
    visemes = {v.name: v for v in load_toml(root / "visemes.toml", VisemesFile).viseme}

    path = root / "corpus.toml"
    table = load_toml(path, CorpusFile)
    for key, names, kind in (
        ("vowels", table.vowels, "vowel"),
        ("consonants", table.consonants, "consonant"),
    ):
        for n, v in enumerate(names):
            if v not in visemes or visemes[v].kind != kind:
                raise ConfigError(path, f"{key}[{n}]", f"a {kind} viseme of visemes.toml", v)
    if table.carrier not in visemes:
        raise ConfigError(path, "carrier", "a viseme defined in visemes.toml", table.carrier)

    experiments = load_toml(root / "experiments.toml", ExperimentsFile).experiment

    path = root / "words.toml"
    word_table = load_toml(path, WordsFile)
    partial = Corpus(
        visemes,
        table.vowels,
        table.consonants,
        table.carrier,
        table.repetitions,
        table.speeds_spm,
        experiments,
        (),
        word_table.repetitions,
    )
    words = []
    for n, row in enumerate(word_table.word):
        try:
            seq = parse_viseme_notation(row.text, partial)
        except InputError as exc:
            raise ConfigError(
                path, f"word[{n}].text", f"viseme notation ({exc})", got=row.text
            ) from None
        words.append(Word(row.number, row.text, seq))
    return replace(partial, words=tuple(words))

"""The paper's tables as data: visemes (Table 2), the VCV corpus (Table 3), experiments
(Table 4) and evaluation words (Table 6), loaded from ``configs/`` and validated.

A malformed config raises :class:`visemecap.errors.ConfigError` naming the file, the key and
what was expected.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from visemecap.errors import ConfigError, InputError
from visemecap.paths import CONFIGS

VISEME_KINDS = ("neutral", "vowel", "consonant")
VISEME_TYPES = ("static", "coarticulated1", "coarticulated2", "coarticulated3")
RANGE_TYPES = ("none", "type1", "type2", "type3")
INTERPOLATIONS = ("spline", "constraints")


@dataclass(frozen=True)
class Phoneme:
    ipa: str
    example: str


@dataclass(frozen=True)
class Viseme:
    name: str
    kind: str  # neutral | vowel | consonant
    representative: str  # IPA of the representative phoneme ("" for NEUTRAL)
    phonemes: tuple[Phoneme, ...]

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


@dataclass(frozen=True)
class Experiment:
    number: int
    viseme_type: str  # static | coarticulated1..3
    range_type: str  # none | type1..3
    enhanced: bool  # local acceleration limits from Type 4 data
    interpolation: str  # spline | constraints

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


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise InputError(f"{path}: config file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None


def _get(table: dict, key: str, kind: type | tuple, path: Path, expected: str, prefix: str = ""):
    full = f"{prefix}{key}"
    if key not in table:
        raise ConfigError(path, full, expected, got="(missing)")
    value = table[key]
    if not isinstance(value, kind) or (isinstance(value, bool) and kind in (int, (int,))):
        raise ConfigError(path, full, expected, got=value)
    return value


def _load_visemes(path: Path) -> dict[str, Viseme]:
    data = _read_toml(path)
    entries = _get(data, "viseme", list, path, "a list of [[viseme]] tables")
    visemes: dict[str, Viseme] = {}
    for n, entry in enumerate(entries):
        pre = f"viseme[{n}]."
        name = _get(entry, "name", str, path, "a viseme name", pre)
        kind = _get(entry, "kind", str, path, f"one of {VISEME_KINDS}", pre)
        if kind not in VISEME_KINDS:
            raise ConfigError(path, pre + "kind", f"one of {VISEME_KINDS}", got=kind)
        if kind == "vowel" and name != name.lower():
            raise ConfigError(path, pre + "name", "a lower-case name for a vowel", got=name)
        if kind == "consonant" and name != name.upper():
            raise ConfigError(path, pre + "name", "an upper-case name for a consonant", got=name)
        rep = _get(entry, "representative", str, path, "the representative phoneme (IPA)", pre)
        phon = _get(entry, "phonemes", list, path, "a list of {ipa, example} tables", pre)
        phonemes = []
        for m, p in enumerate(phon):
            if not isinstance(p, dict):
                raise ConfigError(path, f"{pre}phonemes[{m}]", "an {ipa, example} table", got=p)
            phonemes.append(
                Phoneme(
                    _get(p, "ipa", str, path, "IPA text", f"{pre}phonemes[{m}]."),
                    _get(p, "example", str, path, "an example word", f"{pre}phonemes[{m}]."),
                )
            )
        if name in visemes:
            raise ConfigError(path, pre + "name", "a name not used before", got=name)
        visemes[name] = Viseme(name, kind, rep, tuple(phonemes))
    return visemes


def load_corpus(config_dir: Path | str | None = None) -> Corpus:
    """Load and validate the paper's tables from ``config_dir`` (default: ``configs/``)."""
    return _load_corpus_cached(str(Path(config_dir) if config_dir else CONFIGS))


@lru_cache(maxsize=4)
def _load_corpus_cached(config_dir: str) -> Corpus:
    root = Path(config_dir)
    visemes = _load_visemes(root / "visemes.toml")

    path = root / "corpus.toml"
    data = _read_toml(path)
    vowels = tuple(_get(data, "vowels", list, path, "a list of vowel viseme names"))
    consonants = tuple(_get(data, "consonants", list, path, "a list of consonant viseme names"))
    for key, names, kind in (("vowels", vowels, "vowel"), ("consonants", consonants, "consonant")):
        for v in names:
            if v not in visemes or visemes[v].kind != kind:
                raise ConfigError(path, key, f"{kind} visemes defined in visemes.toml", got=v)
    carrier = _get(data, "carrier", str, path, "the carrier consonant viseme (e.g. 'D')")
    if carrier not in visemes:
        raise ConfigError(path, "carrier", "a viseme defined in visemes.toml", got=carrier)
    reps = _get(data, "repetitions", int, path, "a positive integer")
    if reps < 1:
        raise ConfigError(path, "repetitions", "a positive integer", got=reps)
    speeds = _get(data, "speeds_spm", list, path, "a list of tempos in syllables per minute")
    if not speeds or not all(
        isinstance(s, int) and not isinstance(s, bool) and 30 <= s <= 600 for s in speeds
    ):
        raise ConfigError(
            path, "speeds_spm", "integers from 30 to 600 (syllables per minute)", got=speeds
        )

    path = root / "experiments.toml"
    data = _read_toml(path)
    rows = _get(data, "experiment", list, path, "a list of experiment tables")
    experiments = []
    for n, row in enumerate(rows):
        pre = f"experiment[{n}]."
        vt = _get(row, "viseme_type", str, path, f"one of {VISEME_TYPES}", pre)
        rt = _get(row, "range_type", str, path, f"one of {RANGE_TYPES}", pre)
        it = _get(row, "interpolation", str, path, f"one of {INTERPOLATIONS}", pre)
        for key, value, allowed in (
            ("viseme_type", vt, VISEME_TYPES),
            ("range_type", rt, RANGE_TYPES),
            ("interpolation", it, INTERPOLATIONS),
        ):
            if value not in allowed:
                raise ConfigError(path, pre + key, f"one of {allowed}", got=value)
        enhanced = _get(row, "enhanced", bool, path, "true or false", pre)
        experiments.append(
            Experiment(_get(row, "number", int, path, "an integer", pre), vt, rt, enhanced, it)
        )
    numbers = [e.number for e in experiments]
    if numbers != list(range(len(numbers))):
        raise ConfigError(path, "experiment[].number", "numbers 0, 1, 2, ... in order", got=numbers)

    path = root / "words.toml"
    data = _read_toml(path)
    word_reps = _get(data, "repetitions", int, path, "a positive integer")
    rows = _get(data, "word", list, path, "a list of word tables")
    partial = Corpus(
        visemes, vowels, consonants, carrier, reps, tuple(speeds), tuple(experiments), (), word_reps
    )
    words = []
    for n, row in enumerate(rows):
        pre = f"word[{n}]."
        text = _get(row, "text", str, path, "a word in viseme notation", pre)
        try:
            seq = parse_viseme_notation(text, partial)
        except InputError as exc:
            raise ConfigError(path, pre + "text", f"viseme notation ({exc})", got=text) from None
        words.append(Word(_get(row, "number", int, path, "an integer", pre), text, seq))
    return Corpus(
        visemes,
        vowels,
        consonants,
        carrier,
        reps,
        tuple(speeds),
        tuple(experiments),
        tuple(words),
        word_reps,
    )

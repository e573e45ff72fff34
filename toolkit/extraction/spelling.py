"""Plain Mexican-Spanish spelling to visemes (the paper's Table 2).

Letters to visemes, Mexican pronunciation (seseo: c before e/i, s and z sound /s/; yeísmo:
ll and consonantal y sound alike):

====================  ========  ==========================================================
spelling              viseme    note
====================  ========  ==========================================================
a á / e é / i í       a / e / i
o ó u ú ü w           o         /u/ belongs to the /o/ viseme (Table 2: cuna)
y                     i / CH    a vowel at the end or before a consonant (hoy, y); before a
                                vowel a consonant, like ll (yo)
b m p v               B         v is /b/ in Spanish (Table 2)
ch, ll                CH        /tʃ/ chorro, /ʎ/ lluvia
d t s z, c + e/i      D         /d/ /t/ /s/; ce, ci sound /s/ in Mexico
c (other), k, qu+e/i  K         /k/; the u of que, qui is silent
g, j, gu+e/i          J         /x/ and /g/ share J (Table 2); the u of gue, gui is silent
                                (gü keeps it: pingüino -> ...J o i...)
x                     K D       /ks/ (taxi); J in the words that keep the old spelling of
                                /x/: México, mexicano, Oaxaca, Texas, Xalapa, Xavier,
                                Ximena and their derivatives (``_X_AS_J``); D at the start
                                of other words (xilófono /s/)
f                     F
n ñ                   N         n before b, v, p or m (also across a space: un beso) is
                                /m/, so B
r rr                  R
l                     L
h                     —         silent (except in ch)
====================  ========  ==========================================================

Spaces, hyphens and apostrophes separate words and are skipped (the visemes run on, as in
connected speech); punctuation (¿ ? ¡ ! , . ; : … quotes, brackets, dashes) is skipped too
and ends a phrase (no assimilation across it). Any other character is an error that names
it and its position.
"""

from __future__ import annotations

import unicodedata

from visemecap.errors import InputError

_VOWELS = {
    "a": "a",
    "á": "a",
    "e": "e",
    "é": "e",
    "i": "i",
    "í": "i",
    "o": "o",
    "ó": "o",
    "u": "o",
    "ú": "o",
    "ü": "o",
}
_SIMPLE = {
    "b": "B",
    "m": "B",
    "p": "B",
    "v": "B",
    "d": "D",
    "t": "D",
    "s": "D",
    "z": "D",
    "k": "K",
    "g": "J",
    "j": "J",
    "f": "F",
    "n": "N",
    "ñ": "N",
    "r": "R",
    "l": "L",
    "w": "o",
}
_SEPARATORS = set(" -'’\t\n")
_PUNCTUATION = set("¿?¡!,.;:…\"«»“”‘()[]—–")
_BILABIAL = set("bvpm")
#: beginnings of words whose x is /x/ (the spelling kept from before the sound changed)
_X_AS_J = ("mexic", "oaxac", "texas", "texan", "xalap", "xavier", "ximen", "xalisc")
_FRONT = set("eéií")


def spelling_to_visemes(text: str) -> tuple[str, ...]:
    """Viseme sequence of Mexican-Spanish ``text``, e.g. ``"dramáticamente"`` ->
    ``("D","R","a","B","a","D","i","K","a","B","e","N","D","e")``.

    Raises
    ------
    InputError
        naming the first character that has no viseme (and its position), or an empty result.
    """
    s = unicodedata.normalize("NFC", text).lower()
    out: list[str] = []
    i, n = 0, len(s)

    def nxt(k: int = 1) -> str:
        return s[i + k] if i + k < n else ""

    def next_letter() -> str:
        """The next letter after ``i`` within the phrase (spaces skipped, not punctuation)."""
        k = i + 1
        while k < n and s[k] in _SEPARATORS:
            k += 1
        return s[k] if k < n else ""

    def word_at(k: int) -> tuple[str, int]:
        """The word around ``k`` without accents, and ``k``'s position in it."""
        a = k
        while a > 0 and s[a - 1].isalpha():
            a -= 1
        b = k
        while b < n and s[b].isalpha():
            b += 1
        plain = unicodedata.normalize("NFD", s[a:b])
        return "".join(c for c in plain if not unicodedata.combining(c)), k - a

    while i < n:
        ch = s[i]
        if ch in _SEPARATORS or ch in _PUNCTUATION:
            i += 1
            continue
        if ch == "c" and nxt() == "h":
            out.append("CH")
            i += 2
            continue
        if ch == "l" and nxt() == "l":
            out.append("CH")
            i += 2
            continue
        if ch == "r" and nxt() == "r":
            out.append("R")
            i += 2
            continue
        if ch == "q":
            if nxt() == "u":
                out.append("K")
                i += 2 if nxt(2) in _FRONT else 1  # que, qui: the u is silent
                continue
            raise InputError(
                f"cannot map 'q' at position {i + 1} of '{text}': in Spanish q "
                f"is always followed by u (que, qui)"
            )
        if ch == "g" and nxt() == "u" and nxt(2) in _FRONT:
            out.append("J")
            i += 2
            continue  # gue, gui: the u is silent
        if ch == "c":
            out.append("D" if nxt() in _FRONT else "K")
            i += 1
            continue
        if ch == "h":
            i += 1
            continue  # silent
        if ch == "x":
            word, at = word_at(i)
            if word.startswith(_X_AS_J):
                out.append("J")
            elif at == 0:
                out.append("D")  # xilófono, Xochimilco: /s/
            else:
                out += ["K", "D"]
            i += 1
            continue
        if ch == "n" and next_letter() in _BILABIAL:
            out.append("B")  # /m/: un beso, envío, inmóvil
            i += 1
            continue
        if ch == "y":
            out.append("CH" if nxt() in _VOWELS else "i")
            i += 1
            continue
        if ch in _VOWELS:
            out.append(_VOWELS[ch])
            i += 1
            continue
        if ch in _SIMPLE:
            out.append(_SIMPLE[ch])
            i += 1
            continue
        shown = repr(ch) if not ch.isprintable() or ch.isspace() else f"'{ch}'"
        raise InputError(
            f"cannot map {shown} at position {i + 1} of '{text}' to a viseme: "
            f"use Spanish letters (a-z, á é í ó ú ü ñ), spaces, hyphens or punctuation"
        )
    if not out:
        raise InputError(f"'{text}' has no pronounced letters (h alone is silent)")
    return tuple(out)


def text_to_visemes(text: str, mode: str = "auto", corpus=None) -> tuple[str, ...]:
    """Visemes of ``text`` in the paper's notation (``"oCHiRo"``) or in plain spelling.

    ``mode``: ``"notation"``, ``"spelling"`` or ``"auto"`` (notation when the text has an
    upper-case letter and parses as notation, spelling otherwise).
    """
    from visemecap.corpus import parse_viseme_notation

    if mode == "notation":
        return parse_viseme_notation(text, corpus)
    if mode == "spelling":
        return spelling_to_visemes(text)
    if mode != "auto":
        raise InputError(f"mode must be auto, notation or spelling, got {mode!r}")
    if any(c.isupper() for c in text):
        try:
            return parse_viseme_notation(text, corpus)
        except InputError:
            pass
    return spelling_to_visemes(text)

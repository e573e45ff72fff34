"""``toolkit visemes TEXT``: the viseme sequence of a word (spelling or the paper's notation)."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "visemes",
        description="Print the visemes (paper Table 2) of plain Mexican-Spanish spelling, e.g. "
        "'dramáticamente' -> D R a B a D i K a B e N D e (ch, ll -> CH; rr -> R; "
        "ñ -> N; silent h; qu, gu before e/i; c, s, z -> D; v -> B; x -> K D, but J in "
        "México, Oaxaca, Texas...; n before b, v, p, m -> B; punctuation skipped), or of the "
        "paper's notation, e.g. 'oCHiRo' (consonant visemes upper case).",
    )
    p.add_argument("text", help="a word or phrase")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--notation",
        action="store_true",
        help="read TEXT as viseme notation (default: notation if it has capitals "
        "and parses as such, spelling otherwise)",
    )
    g.add_argument("--spelling", action="store_true", help="read TEXT as plain spelling")
    p.set_defaults(func=run)


def run(args) -> int:
    from visemecap.toolkit.extraction.spelling import text_to_visemes

    mode = "notation" if args.notation else "spelling" if args.spelling else "auto"
    print(" ".join(text_to_visemes(args.text, mode)))
    return 0

"""``toolkit board render``: a printable calibration board at exact physical size.

``toolkit board FILE`` is the old spelling of ``toolkit board render FILE``, kept for one release.
"""

from __future__ import annotations


def register(sub) -> None:
    group = sub.add_parser(
        "board",
        description="Commands on calibration boards defined in TOML files (docs/calibration.md).",
    )
    verbs = group.add_subparsers(dest="board_command", metavar="COMMAND")
    group.set_defaults(func=lambda args: (group.print_help(), 2)[1])
    p = verbs.add_parser(
        "render",
        help="render a calibration board to SVG or PDF at exact size",
        description="Draw the board defined in a TOML file (see docs/calibration.md) as a vector SVG or PDF at "
        "exact physical size, with the board's definition printed in the margin. Print at 100 % "
        "(actual size, no fit-to-page) and measure a square or tag before calibrating.",
    )
    p.add_argument(
        "board", metavar="FILE", help="board TOML (a path, or a name in configs/boards/)"
    )
    p.add_argument("--out", required=True, metavar="FILE", help="output file, .svg or .pdf")
    p.set_defaults(func=run)


def run(args) -> int:
    from visemecap.calibration.boards import load_board
    from visemecap.calibration.render import page_layout, write_board

    board = load_board(args.board)
    out = write_board(board, args.out)
    w, h, *_ = page_layout(board)
    print(
        f"wrote {out} ({w:.1f} x {h:.1f} mm page, pattern {board.pattern_size_mm[0]:.1f} x "
        f"{board.pattern_size_mm[1]:.1f} mm)"
    )
    return 0

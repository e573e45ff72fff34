"""``toolkit board render``: a printable calibration board at exact physical size.

``toolkit board FILE`` is the old spelling of ``toolkit board render FILE``, kept for one release.
"""

from __future__ import annotations

import sys
from pathlib import Path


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
        description="Draw the board defined in a TOML file (see docs/calibration.md) as a "
        "vector SVG or PDF at "
        "exact physical size, with a 100 mm check ruler and the board's definition beside it. With "
        "--paper the board is placed on that page (portrait or landscape) or refused, saying the "
        "largest square or tag size that fits (exit 4). Print at 100 % (actual size, no "
        "fit-to-page) and check the ruler before calibrating.",
    )
    p.add_argument(
        "board", metavar="FILE", help="board TOML (a path, or a name in configs/boards/)"
    )
    p.add_argument(
        "--out",
        required=True,
        metavar="FILE",
        help="output file, .svg or .pdf ('-': standard output, SVG unless --format pdf)",
    )
    p.add_argument(
        "--format", choices=("svg", "pdf"), help="output format (default: --out's extension)"
    )
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    p.add_argument(
        "--paper",
        metavar="a4|a3|letter|WxH_mm",
        help="page to fit the board on at exact scale: a4 (210 x 297 mm), a3 (297 x 420 mm), "
        "letter (215.9 x 279.4 mm) or WIDTHxHEIGHT in mm (e.g. 300x400_mm); default: a page "
        "cut to the board",
    )
    p.add_argument(
        "--printer-margin",
        type=float,
        default=5.0,
        metavar="MM",
        help="border of the paper the printer cannot print on, mm (with --paper)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from visemecap.calibration.boards import load_board
    from visemecap.calibration.render import write_board
    from visemecap.errors import InputError
    from visemecap.outputs import check_outputs, is_stdout, output_file

    if not 0 <= args.printer_margin < 50:
        raise InputError(f"--printer-margin {args.printer_margin}: expected 0 to 50 mm")
    out = Path(args.out)
    ext = f".{args.format}" if args.format else ".svg" if is_stdout(out) else out.suffix.lower()
    if ext not in (".svg", ".pdf"):
        raise InputError(
            f"{out}: unknown output format {ext or '(none)'}; use a .svg or .pdf file name "
            f"(or --format)"
        )
    board = load_board(args.board)
    check_outputs({"--out": out}, (args.board,), force=args.force)
    with output_file(out, force=args.force, suffix=ext) as tmp:
        _, lay = write_board(board, tmp, args.paper, args.printer_margin)
    page = "page cut to the board" if lay.paper == "fitted" else lay.paper
    print(
        f"wrote {out} ({lay.width:.1f} x {lay.height:.1f} mm, {page}; pattern "
        f"{board.pattern_size_mm[0]:.1f} x {board.pattern_size_mm[1]:.1f} mm at exact scale; "
        "print at 100 % and check the 100 mm ruler)",
        file=sys.stderr if is_stdout(out) else sys.stdout,
    )
    return 0

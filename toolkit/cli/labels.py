"""``toolkit labels auto|export|import ANALYSIS``: automatic labels, labels to and from Praat."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from visemecap.errors import InputError
from visemecap.outputs import make_output_folder, take_file
from visemecap.progress import add_quiet_option, progress

from . import label


def register(sub) -> None:
    p = sub.add_parser(
        "labels",
        description="Label every take automatically (auto), or move viseme labels between an "
        "analysis file and Praat TextGrids (export, import), one per take (<take_id>.TextGrid, "
        "point tier 'visemes'; tier 'confidence' for reference). Imported labels are stored "
        "with source=manual and win over auto labels in later stages.",
    )
    s = p.add_subparsers(dest="labels_command", metavar="ACTION")
    label.register(s)
    e = s.add_parser(
        "export",
        help="write one TextGrid per labelled take",
        description="Write <DIR>/<take_id>.TextGrid for every take with labels "
        "(manual where present, else auto), and <DIR>/<take_id>.wav beside each when the raw "
        "session was recorded with a microphone, so Praat opens both.",
    )
    e.add_argument("analysis", help="analysis file (.analysis.h5)")
    e.add_argument("--textgrid", required=True, type=Path, help="folder to write (created)")
    e.add_argument("--takes", default=None, help="only these take ids (comma-separated)")
    e.add_argument("--force", action="store_true", help="overwrite existing TextGrids")
    add_quiet_option(e)
    e.set_defaults(func=run_export)
    i = s.add_parser(
        "import",
        help="read corrected TextGrids as manual labels",
        description="Read every <take_id>.TextGrid in DIR and store its 'visemes' "
        "tier as the take's manual labels. Every file is checked "
        "first (the take exists, the points are its prompt's visemes "
        "in order, inside the take); nothing is stored if one fails.",
    )
    i.add_argument("analysis", help="analysis file (.analysis.h5)")
    i.add_argument("--textgrid", required=True, type=Path, help="folder with the TextGrids")
    i.add_argument(
        "--changed-only",
        action="store_true",
        help="import only TextGrids whose instants differ from the stored labels",
    )
    add_quiet_option(i)
    i.set_defaults(func=run_import)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_export(args) -> int:
    from visemecap.toolkit.analysis_file import AnalysisFile
    from visemecap.toolkit.extraction.textgrid import SUFFIX, write_textgrid

    with AnalysisFile.open(args.analysis, "r") as a:
        wanted = (
            None if args.takes is None else [t.strip() for t in args.takes.split(",") if t.strip()]
        )
        known = set(a.takes())
        for t in wanted or []:
            if t not in known:
                raise InputError(f"{args.analysis}: no take {t!r}")
        labels = dict(a.iter_labels(prefer=("manual", "auto")))
        todo = [t for t in (wanted or a.takes()) if t in labels]
        if not todo:
            raise InputError(
                f"{args.analysis}: no labelled takes to export; run 'toolkit labels auto' first"
            )
        make_output_folder(args.textgrid, "--textgrid")
        clash = [t for t in todo if take_file(args.textgrid, t, SUFFIX).exists()]
        if clash and not args.force:
            raise InputError(
                f"{args.textgrid}: {len(clash)} TextGrids exist already (e.g. "
                f"{clash[0]}{SUFFIX}); add --force to overwrite them"
            )
        for tid in progress(
            todo,
            desc="export",
            unit="take",
            leave=False,
            disable=len(todo) < 200,
            quiet=args.quiet,
        ):
            lab = labels[tid]
            times = a.read_take(tid).times_s
            write_textgrid(
                take_file(args.textgrid, tid, SUFFIX),
                lab.visemes,
                lab.times_s,
                lab.confidence,
                lab.source,
                float(times[0]),
                float(times[-1]),
            )
    print(f"wrote {len(todo)} TextGrids to {args.textgrid}")
    _write_sound(args, todo)
    return 0


def _write_sound(args, takes: list[str]) -> None:
    """The takes' WAVs beside their TextGrids, when the raw session has sound."""
    from visemecap.toolkit.take_sound import has_sound, raw_session_of, write_take_wavs

    try:
        raw = raw_session_of(args.analysis)
    except InputError as exc:
        print(f"no WAV files: {exc}", file=sys.stderr)
        return
    if has_sound(raw):
        paths = write_take_wavs(raw, args.textgrid, takes, force=args.force)
        print(f"wrote {len(paths)} WAV files beside them (the sound of {raw})")


def run_import(args) -> int:
    from visemecap.toolkit.analysis_file import AnalysisFile, Labels
    from visemecap.toolkit.extraction.textgrid import SUFFIX, check_against_prompt, read_textgrid

    if not args.textgrid.is_dir():
        raise InputError(f"{args.textgrid}: no such folder")
    files = sorted(args.textgrid.glob(f"*{SUFFIX}"))
    if not files:
        raise InputError(f"{args.textgrid}: no *{SUFFIX} files")
    with AnalysisFile.open(args.analysis, "r+", stage="labels-import") as a:
        known = set(a.takes())
        grids = []
        for f in progress(
            files,
            desc="checking",
            unit="file",
            leave=False,
            disable=len(files) < 200,
            quiet=args.quiet,
        ):
            tg = read_textgrid(f)
            if tg.take_id not in known:
                raise InputError(
                    f"{f}: there is no take {tg.take_id!r} in {args.analysis} "
                    f"(the file name must be <take_id>{SUFFIX}); nothing imported"
                )
            c = a.read_take(tg.take_id)
            check_against_prompt(tg, c.sequence, float(c.times_s[0]), float(c.times_s[-1]))
            grids.append(tg)
        n = 0
        for tg in grids:
            if args.changed_only:
                old = a.read_labels(tg.take_id, prefer=("manual", "auto"))
                if (
                    old is not None
                    and len(old.times_s) == len(tg.times_s)
                    and np.allclose(old.times_s, tg.times_s, atol=1e-4, rtol=0)
                ):
                    continue
            a.write_labels(
                tg.take_id, Labels(tg.visemes, tg.times_s, "manual", np.ones(len(tg.times_s)))
            )
            n += 1
    print(f"imported manual labels for {n} takes from {args.textgrid}")
    return 0

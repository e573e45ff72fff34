"""``toolkit labels auto ANALYSIS``: automatic viseme labels for every take of an analysis file.

A verb of the ``toolkit labels`` group (:mod:`.labels`); ``toolkit label`` is its old spelling,
kept for one release."""

from __future__ import annotations

from visemecap.errors import InputError
from visemecap.progress import add_quiet_option, progress


def register(sub) -> None:
    p = sub.add_parser(
        "auto",
        help="label the viseme instants of every take automatically",
        description="Find the instant each viseme of every take is produced (the speed minimum "
        "of the PC curves near where the metronome beats and the protocol put it) "
        "and store it with source=auto and a confidence. Takes whose curves do not "
        "fit their prompt (beats missing, no movement, no hold, a different item) "
        "are flagged and not labelled; the 'labelling' table of the analysis file "
        "lists every take's status. Manual labels (toolkit labels import) are kept "
        "and win over auto labels in later stages. The beats come from the raw "
        "session the analysis file names (or --raw).",
    )
    p.add_argument("analysis", help="analysis file (.analysis.h5)")
    p.add_argument(
        "--raw",
        default=None,
        help="raw session file with the beats (default: the one the analysis file names)",
    )
    p.add_argument(
        "--no-item-check",
        action="store_true",
        help="do not flag takes that fit another item better than their own",
    )
    add_quiet_option(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from visemecap.toolkit.analysis_file import AnalysisFile
    from visemecap.toolkit.extraction import labelling
    from visemecap.toolkit.extraction.store import (
        label_inputs,
        raw_session_path,
        read_beats,
        store_auto_labels,
    )

    steps = progress(total=4, desc="label", unit="step", leave=False, quiet=args.quiet)
    with AnalysisFile.open(args.analysis, "r+", stage="label") as a:
        if not a.takes():
            raise InputError(
                f"{args.analysis}: no takes with PC curves; reconstruct the session "
                f"first ('toolkit reconstruct') or simulate one "
                f"('toolkit simulate-corpus')"
            )
        raw = raw_session_path(a, args.raw)
        beats, windows = read_beats(raw)
        steps.update()
        steps.set_description("reading curves")
        inputs = label_inputs(a, beats, windows)
        steps.update()
        steps.set_description(f"labelling {len(inputs)} takes")
        results = labelling.label_takes(inputs, check_items=not args.no_item_check)
        steps.update()
        steps.set_description("writing labels")
        settings = {
            "raw_session": str(raw),
            "gap_fraction": labelling.GAP_FRACTION,
            "session_lag_s": dict(labelling.LAST_LAG),
            "item_check": not args.no_item_check,
        }
        counts = store_auto_labels(a, results, settings)
        steps.update()
    steps.close()
    print(f"{args.analysis}: labelled {counts['labelled']} takes, flagged {counts['flagged']}")
    for r in results:
        if r.flags:
            print(f"  flagged {r.take_id}: {'; '.join(r.flags)}")
    if counts["labelled"] == 0:
        raise InputError("no take could be labelled (see the flags above)")
    return 0

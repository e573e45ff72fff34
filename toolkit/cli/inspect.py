"""``toolkit inspect FILE``: a summary of an analysis file (or of a raw session file).

Exits 3 (InputError) with a clear message on a missing, truncated, corrupt or foreign file.
"""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "inspect",
        description="Print a summary of a visemecap analysis file (takes, labels by source, "
        "truth, library, evaluations) or raw session file (the same as `rig inspect`). Exits 3 "
        "with a message when the file is missing, truncated, corrupt or not a visemecap file.",
    )
    p.add_argument("file", help="analysis file (.analysis.h5) or raw session (.h5)")
    p.add_argument("--takes", action="store_true", help="also list every take, one per line")
    p.add_argument(
        "--json", action="store_true", help="print the summary as one JSON object instead"
    )
    p.set_defaults(func=run)


def run(args) -> int:
    import json

    from visemecap.file_kinds import ANALYSIS_FORMAT, file_format
    from visemecap.rig.session_file import RawSession

    if file_format(args.file) == ANALYSIS_FORMAT:
        from visemecap.toolkit.analysis_file import AnalysisFile
        from visemecap.toolkit.analysis_summary import analysis_summary, summarise_analysis

        with AnalysisFile.open(args.file, "r") as a:
            if args.json:
                print(json.dumps(analysis_summary(a, list_takes=args.takes), indent=1))
            else:
                print(summarise_analysis(a, list_takes=args.takes))
        return 0
    from visemecap.rig.session_summary import raw_summary, summarise_raw

    with RawSession.open(args.file) as s:
        if args.json:
            print(json.dumps(raw_summary(s, list_takes=args.takes), indent=1))
        else:
            print(summarise_raw(s, list_takes=args.takes))
    return 0

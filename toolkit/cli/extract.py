"""``toolkit extract ANALYSIS --out library.json``: the viseme library (Types 0-4)."""

from __future__ import annotations

import json
from pathlib import Path

from visemecap.errors import InputError
from visemecap.progress import add_quiet_option, progress


def register(sub) -> None:
    p = sub.add_parser(
        "extract",
        description="From the labelled takes of one speaker at one speed (manual labels where a "
        "take has them, auto labels otherwise, never truth; takes the labeller "
        "flagged are left out unless labelled by hand), extract for each of the 7 "
        "PCs: Type 0 (static visemes), Types 1-3 (coarticulated centres and ranges "
        "at three levels of context) and Type 4 (acceleration ranges between "
        "consecutive visemes in context). Every cell records how many executions "
        "back it and is flagged below --min-count. The library is stored in the "
        "analysis file and written as JSON (schema: docs/library-schema.md).",
    )
    p.add_argument("analysis", help="analysis file (.analysis.h5), labelled")
    p.add_argument("--out", required=True, type=Path, help="JSON file to write")
    p.add_argument(
        "--min-count", type=int, default=5, help="flag cells backed by fewer executions (default 5)"
    )
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    add_quiet_option(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from visemecap.toolkit.analysis_file import AnalysisFile
    from visemecap.toolkit.extraction.library import extract_library
    from visemecap.toolkit.extraction.store import labelled_takes

    if args.min_count < 1:
        raise InputError("--min-count must be at least 1")
    if args.out.exists() and not args.force:
        raise InputError(f"{args.out} exists; choose another --out or add --force")
    if not args.out.parent.is_dir():
        raise InputError(f"{args.out.parent}: no such folder")
    steps = progress(
        total=3, desc="reading labelled takes", unit="step", leave=False, quiet=args.quiet
    )
    with AnalysisFile.open(args.analysis, "r+", stage="extract") as a:
        takes, skipped = labelled_takes(a)
        steps.update()
        steps.set_description(f"extracting from {len(takes)} takes")
        meta = a.metadata
        if meta.speed_spm is None:
            raise InputError(
                f"{args.analysis}: mixed speeds in one analysis file; a library is "
                f"per speaker and speed: extract from one session at a time"
            )
        lib = extract_library(
            takes, meta.speaker, meta.speed_spm, min_count=args.min_count, skipped=skipped
        )
        doc = lib.to_dict()
        steps.update()
        steps.set_description("writing")
        a.write_library(doc)
        from visemecap.atomic import atomic_open

        with atomic_open(args.out, "w", encoding="utf-8") as fh:
            fh.write(json.dumps(doc, indent=1))
        steps.update()
    steps.close()
    low = sum(c["low_count"] for t in doc["types"].values() for c in t.values())
    cells = sum(len(t) for t in doc["types"].values())
    print(
        f"library of {meta.speaker} at {meta.speed_spm:g} spm from {lib.takes_used} takes "
        f"(labels: {', '.join(f'{k} {v}' for k, v in lib.label_sources.items())}): "
        f"{cells} cells, {low} below {args.min_count} executions"
    )
    if skipped:
        print("left out: " + ", ".join(f"{v} takes ({k})" for k, v in skipped.items()))
    print(f"written to {args.out} and stored in {args.analysis}")
    return 0

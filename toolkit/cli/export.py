"""``toolkit export FILE --what pcs|labels --format csv [--out FILE]``.

CSV with a header row (formats in docs/analysis-format.md):
``take_id,time_s,pc1,...,pc7`` (one row per frame) and ``take_id,index,viseme,time_s,source``
(one row per label; by default manual labels where a take has them, else auto; never the
simulator's truth unless ``--source truth``).
"""
from __future__ import annotations

import io

from rig.cli.export import csv_field, open_output
from toolkit.analysis_file import N_PCS, AnalysisFile
from visemecap.errors import InputError

PCS_HEADER = ["take_id", "time_s"] + [f"pc{i + 1}" for i in range(N_PCS)]
LABELS_HEADER = ["take_id", "index", "viseme", "time_s", "source"]
SOURCES = {"preferred": ("manual", "auto"), "manual": ("manual",), "auto": ("auto",),
           "truth": ("truth",)}


def register(sub) -> None:
    p = sub.add_parser(
        "export", help="export PC curves or viseme labels of an analysis file as CSV",
        description="Write PC curves (take_id,time_s,pc1,...,pc7: one row per frame, time in "
                    "seconds from the take's start) or viseme labels (take_id,index,viseme,"
                    "time_s,source: one row per label, index from 0 within the take) of an "
                    "analysis file as CSV with a header row. Labels default to the preferred "
                    "source per take: manual where present, else auto; the simulator's ground "
                    "truth only with --source truth.")
    p.add_argument("file", help="analysis file")
    p.add_argument("--what", required=True, choices=["pcs", "labels"], help="what to export")
    p.add_argument("--format", default="csv", choices=["csv"], help="output format (csv)")
    p.add_argument("--out", help="output file (default: standard output)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--source", default="preferred", choices=list(SOURCES),
                   help="labels: which source (default: manual, else auto)")
    p.add_argument("--take", action="append", metavar="ID",
                   help="only this take (repeat for several)")
    p.set_defaults(func=run)


def run(args) -> int:
    with AnalysisFile.open(args.file) as a, open_output(args.out, args.force) as out:
        takes = None
        if args.take:
            missing = [t for t in args.take if t not in a.takes()]
            if missing:
                raise InputError(f"{args.file}: no take {', '.join(missing)}")
            takes = set(args.take)
        if args.what == "pcs":
            write_pcs(a, out, takes)
        else:
            write_labels(a, out, SOURCES[args.source], takes)
    return 0


def write_pcs(a: AnalysisFile, out, takes: set[str] | None = None) -> None:
    """``take_id,time_s,pc1..pc7``; numbers with 9 significant digits."""
    out.write(",".join(PCS_HEADER) + "\n")
    fmt = ",".join(["%.9g"] * (1 + N_PCS))
    for c in a.iter_takes():
        if takes is not None and c.take_id not in takes:
            continue
        prefix = csv_field(c.take_id) + ","
        buf = io.StringIO()
        for row in zip(c.times_s.tolist(), *c.pcs.T.tolist()):
            buf.write(prefix + fmt % row + "\n")
        out.write(buf.getvalue())


def write_labels(a: AnalysisFile, out, prefer: tuple[str, ...],
                 takes: set[str] | None = None) -> None:
    """``take_id,index,viseme,time_s,source``, labels of the first source in ``prefer``."""
    out.write(",".join(LABELS_HEADER) + "\n")
    for take_id, lab in a.iter_labels(prefer=prefer):
        if takes is not None and take_id not in takes:
            continue
        tid = csv_field(take_id)
        for i, (v, t) in enumerate(zip(lab.visemes, lab.times_s.tolist())):
            out.write(f"{tid},{i},{csv_field(v)},{t:.9g},{lab.source}\n")

"""``toolkit export FILE --what pcs|labels|markers --format csv|c3d [--out FILE]``.

CSV with a header row (formats in docs/analysis-format.md):
``take_id,time_s,pc1,...,pc7`` (one row per frame), ``take_id,index,viseme,time_s,source``
(one row per label; by default manual labels where a take has them, else auto; never the
simulator's truth unless ``--source truth``) and ``take_id,time_s,marker,x_mm,y_mm,z_mm``
(reconstructed head-aligned 3D markers, one row per seen marker sample). ``--what markers
--format c3d --out DIR`` writes one C3D file per take instead.
"""

from __future__ import annotations

import io
from pathlib import Path

from visemecap.csv_output import csv_field, open_output
from visemecap.errors import InputError, UsageError
from visemecap.frame_rate import NOMINAL_FPS
from visemecap.outputs import is_stdout, make_output_folder, take_file
from visemecap.toolkit.analysis_file import N_PCS, AnalysisFile

PCS_HEADER = ["take_id", "time_s"] + [f"pc{i + 1}" for i in range(N_PCS)]
LABELS_HEADER = ["take_id", "index", "viseme", "time_s", "source"]
SOURCES = {
    "preferred": ("manual", "auto"),
    "manual": ("manual",),
    "auto": ("auto",),
    "truth": ("truth",),
}


def register(sub) -> None:
    p = sub.add_parser(
        "export",
        description="Write PC curves (take_id,time_s,pc1,...,pc7: one row per frame, time in "
        "seconds from the take's start) or viseme labels (take_id,index,viseme,"
        "time_s,source: one row per label, index from 0 within the take) of an "
        "analysis file as CSV with a header row. Labels default to the preferred "
        "source per take: manual where present, else auto; the simulator's ground "
        "truth only with --source truth. Reconstructed 3D markers (head-aligned, mm) "
        "as take_id,time_s,marker,x_mm,y_mm,z_mm, or with --format c3d one C3D "
        "file per take in the --out folder.",
    )
    p.add_argument("file", help="analysis file")
    p.add_argument(
        "--what", required=True, choices=["pcs", "labels", "markers"], help="what to export"
    )
    p.add_argument(
        "--format",
        default="csv",
        choices=["csv", "c3d"],
        help="output format (csv; c3d for --what markers, --out is then a folder)",
    )
    p.add_argument("--out", help="output file (default or '-': standard output)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument(
        "--source",
        default="preferred",
        choices=list(SOURCES),
        help="labels: which source (default: manual, else auto)",
    )
    p.add_argument(
        "--take", action="append", metavar="ID", help="only this take (repeat for several)"
    )
    p.set_defaults(func=run)


def run(args) -> int:
    if args.format == "c3d":
        if args.what != "markers" or not args.out or is_stdout(args.out):
            raise UsageError(
                "--format c3d exports --what markers, one file per take, into the folder "
                "given by --out"
            )
        make_output_folder(args.out)
        with AnalysisFile.open(args.file) as a:
            n = write_markers_c3d(a, Path(args.out), set(args.take) if args.take else None)
        print(f"wrote {n} C3D file(s) to {args.out}")
        return 0
    with AnalysisFile.open(args.file) as a, open_output(args.out, args.force, (args.file,)) as out:
        takes = None
        if args.take:
            missing = [t for t in args.take if t not in a.takes()]
            if missing:
                raise InputError(f"{args.file}: no take {', '.join(missing)}")
            takes = set(args.take)
        if args.what == "pcs":
            write_pcs(a, out, takes)
        elif args.what == "markers":
            write_markers(a, out, takes)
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


def write_labels(
    a: AnalysisFile, out, prefer: tuple[str, ...], takes: set[str] | None = None
) -> None:
    """``take_id,index,viseme,time_s,source``, labels of the first source in ``prefer``."""
    out.write(",".join(LABELS_HEADER) + "\n")
    for take_id, lab in a.iter_labels(prefer=prefer):
        if takes is not None and take_id not in takes:
            continue
        tid = csv_field(take_id)
        for i, (v, t) in enumerate(zip(lab.visemes, lab.times_s.tolist())):
            out.write(f"{tid},{i},{csv_field(v)},{t:.9g},{lab.source}\n")


def _marker_takes(a: AnalysisFile, takes: set[str] | None):
    """Takes with reconstructed 3D markers (and their marker names); InputError if none."""
    found = 0
    for c in a.iter_takes():
        if takes is not None and c.take_id not in takes:
            continue
        if c.markers3d is None:
            continue
        names = c.quality.get("marker_names") or [f"m{j}" for j in range(c.markers3d.shape[1])]
        found += 1
        yield c, names
    if not found:
        raise InputError(
            f"{a.path}: no take has 3D markers; they come from `toolkit reconstruct` "
            f"(simulated corpora have PC curves only)"
        )


def write_markers(a: AnalysisFile, out, takes: set[str] | None = None) -> None:
    """``take_id,time_s,marker,x_mm,y_mm,z_mm``, one row per seen marker sample."""
    from visemecap.toolkit.reconstruction.exports import MARKERS_HEADER, write_markers_csv

    out.write(",".join(MARKERS_HEADER) + "\n")
    for c, names in _marker_takes(a, takes):
        write_markers_csv(out, csv_field(c.take_id), c.times_s, c.markers3d, names)


def write_markers_c3d(a: AnalysisFile, folder: Path, takes: set[str] | None = None) -> int:
    """One ``<take>.c3d`` per take in ``folder``; the rate is the median frame rate."""
    import numpy as np

    from visemecap.toolkit.reconstruction.exports import write_c3d

    n = 0
    for c, names in _marker_takes(a, takes):
        fps = 1.0 / float(np.median(np.diff(c.times_s))) if len(c.times_s) > 1 else NOMINAL_FPS
        write_c3d(take_file(folder, c.take_id, ".c3d"), c.markers3d, names, fps)
        n += 1
    return n

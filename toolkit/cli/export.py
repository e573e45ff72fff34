"""``toolkit export FILE --what pcs|labels|markers --format csv|c3d [--out FILE]``.

CSV with a header row (formats in docs/analysis-format.md):
``take_id,time_s,pc1,...,pc7`` (one row per frame), ``take_id,index,viseme,time_s,source``
(one row per label; by default manual labels where a take has them, else auto; never the
simulator's truth unless ``--source truth``) and ``take_id,time_s,marker,x_mm,y_mm,z_mm``
(reconstructed head-aligned 3D markers, one row per seen marker sample). Per-take files in the
folder ``--out DIR`` instead (:mod:`visemecap.toolkit.take_exports`): ``--what markers --format
c3d`` (head-fixed Z-up unless ``--frame camera``, viseme instants as events), ``--what labels
--format rhubarb-tsv|rhubarb-json`` (mouth cues) and ``--what pcs --format gltf`` (the face
mesh animated by the take's PCs). ``--what audio --out DIR`` writes each take's sound as
``DIR/<take_id>.wav`` (from the raw session; FILE may be either).
"""

from __future__ import annotations

import io

from visemecap.csv_output import csv_field, open_output
from visemecap.errors import InputError, UsageError
from visemecap.outputs import is_stdout, make_output_folder
from visemecap.toolkit.analysis_file import N_PCS, AnalysisFile

PCS_HEADER = ["take_id", "time_s"] + [f"pc{i + 1}" for i in range(N_PCS)]
LABELS_HEADER = ["take_id", "index", "viseme", "time_s", "source"]
#: per-take formats -> the --what each exports
PER_TAKE_FORMATS = {
    "c3d": "markers",
    "rhubarb-tsv": "labels",
    "rhubarb-json": "labels",
    "gltf": "pcs",
}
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
        "as take_id,time_s,marker,x_mm,y_mm,z_mm. One file per take in the --out "
        "folder: markers as C3D (--format c3d: head-fixed, Z up, or --frame camera; "
        "the viseme instants as events; triangulation residuals), labels as Rhubarb "
        "Lip Sync mouth cues (--format rhubarb-tsv|rhubarb-json), PCs as the face mesh "
        "animated in glTF 2.0 (--format gltf, .glb files). --what audio writes each take's "
        "sound as <take_id>.wav in the --out folder (time 0 = the take's start, as in its "
        "TextGrid).",
    )
    p.add_argument("file", help="analysis file (or, for --what audio, a raw session)")
    p.add_argument(
        "--what",
        required=True,
        choices=["pcs", "labels", "markers", "audio"],
        help="what to export",
    )
    p.add_argument(
        "--format",
        default="csv",
        choices=["csv", *PER_TAKE_FORMATS],
        help="output format: csv, or one file per take in the --out folder: c3d (--what "
        "markers), rhubarb-tsv or rhubarb-json (--what labels), gltf (--what pcs)",
    )
    p.add_argument(
        "--frame",
        default="head",
        choices=["head", "camera"],
        help="C3D axes: head (head-fixed, X the speaker's left, Y backwards, Z up; default) "
        "or camera (camera 0's axes at the reference head pose, as reconstructed)",
    )
    p.add_argument(
        "--out",
        help="output file (default or '-': standard output); the folder for the per-take formats",
    )
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument(
        "--source",
        default="preferred",
        choices=list(SOURCES),
        help="labels (also the C3D events and the mouth cues): which source (default: "
        "manual, else auto)",
    )
    p.add_argument(
        "--take", action="append", metavar="ID", help="only this take (repeat for several)"
    )
    p.set_defaults(func=run)


def run(args) -> int:
    if args.what == "audio":
        from visemecap.toolkit.take_sound import raw_session_of, write_take_wavs

        if not args.out or is_stdout(args.out):
            raise UsageError("--what audio writes one WAV per take into the folder given by --out")
        paths = write_take_wavs(
            raw_session_of(args.file), make_output_folder(args.out), args.take, force=args.force
        )
        print(f"wrote {len(paths)} WAV file(s) to {args.out}")
        return 0
    if args.format in PER_TAKE_FORMATS:
        return run_per_take(args)
    with AnalysisFile.open(args.file) as a, open_output(args.out, args.force, (args.file,)) as out:
        takes = selected_takes(a, args)
        if args.what == "pcs":
            write_pcs(a, out, takes)
        elif args.what == "markers":
            write_markers(a, out, takes)
        else:
            write_labels(a, out, SOURCES[args.source], takes)
    return 0


def selected_takes(a: AnalysisFile, args) -> set[str] | None:
    """The takes of ``--take`` (None: all); InputError naming those the file lacks."""
    if not args.take:
        return None
    missing = [t for t in args.take if t not in a.takes()]
    if missing:
        raise InputError(f"{args.file}: no take {', '.join(missing)}")
    return set(args.take)


def run_per_take(args) -> int:
    """One file per take into the folder ``--out`` (see :mod:`visemecap.toolkit.take_exports`)."""
    from visemecap.toolkit import take_exports

    if args.what != PER_TAKE_FORMATS[args.format] or not args.out or is_stdout(args.out):
        raise UsageError(
            f"--format {args.format} exports --what {PER_TAKE_FORMATS[args.format]} into the "
            f"folder given by --out"
        )
    with AnalysisFile.open(args.file) as a:
        takes = selected_takes(a, args)
        out, prefer = make_output_folder(args.out), SOURCES[args.source]
        if args.format == "c3d":
            n = take_exports.write_markers_c3d(
                a, out, takes, frame=args.frame, prefer=prefer, force=args.force
            )
        elif args.format == "gltf":
            n = take_exports.write_pcs_gltf(a, out, takes, force=args.force)
        else:
            n = take_exports.write_mouth_cues(
                a, out, args.format, takes, prefer=prefer, force=args.force
            )
    print(f"wrote {n} {args.format} file(s) to {args.out}")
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
        names = list(c.marker_names or [f"m{j}" for j in range(c.markers3d.shape[1])])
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

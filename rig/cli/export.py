"""``rig export SESSION --what beats|takes|markers2d --format csv [--out FILE]``.

CSV with a header row (formats in docs/raw-session-format.md):
``index,device_us,host_ns`` · ``take_id,item,repetition,speed,start_ns,end_ns,status`` ·
``take_id,camera,frame,host_ns,marker,x,y`` (frame: the source's own frame number; x, y in
px, OpenCV convention: pixel centres on integers; markers not seen in a frame have no row).
"""

from __future__ import annotations

import csv
import io

import numpy as np

from visemecap.csv_output import csv_field, open_output
from visemecap.errors import InputError
from visemecap.rig.session_file import RawSession

HEADERS = {
    "beats": ["index", "device_us", "host_ns"],
    "takes": ["take_id", "item", "repetition", "speed", "start_ns", "end_ns", "status"],
    "markers2d": ["take_id", "camera", "frame", "host_ns", "marker", "x", "y"],
}


def register(sub) -> None:
    p = sub.add_parser(
        "export",
        description="Write part of a raw session file as CSV with a header row. beats: "
        "index,device_us,host_ns (every metronome beat). takes: take_id,item,"
        "repetition,speed,start_ns,end_ns,status (effective status; end_ns empty "
        "for an incomplete take). markers2d: take_id,camera,frame,host_ns,marker,"
        "x,y for every frame of every take (frame = the source's own frame "
        "number; x, y in pixels with pixel centres on integers, OpenCV's "
        "convention; a marker not seen in a frame has no row).",
    )
    p.add_argument("session", help="raw session file (.h5)")
    p.add_argument("--what", required=True, choices=sorted(HEADERS), help="what to export")
    p.add_argument("--format", default="csv", choices=["csv"], help="output format (csv)")
    p.add_argument("--out", help="output file (default or '-': standard output)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument(
        "--take",
        action="append",
        metavar="ID",
        help="markers2d: only this take (repeat for several)",
    )
    p.add_argument(
        "--camera",
        action="append",
        metavar="NAME",
        help="markers2d: only this camera (repeat for several)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    with (
        RawSession.open(args.session) as s,
        open_output(args.out, args.force, (args.session,)) as out,
    ):
        if args.what == "beats":
            write_beats(s, out)
        elif args.what == "takes":
            write_takes(s, out)
        else:
            write_markers2d(s, out, takes=args.take, cameras=args.camera)
    return 0


def write_beats(s: RawSession, out) -> None:
    """``index,device_us,host_ns``, one row per beat in recording order."""
    b = s.beats()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(HEADERS["beats"])
    w.writerows(zip(b.index.tolist(), b.device_us.tolist(), b.host_ns.tolist()))


def write_takes(s: RawSession, out) -> None:
    """``take_id,item,repetition,speed,start_ns,end_ns,status`` in recording order."""
    w = csv.writer(out, lineterminator="\n")
    w.writerow(HEADERS["takes"])
    for t in s.takes:
        w.writerow(
            [
                t.take_id,
                t.item,
                t.repetition,
                f"{t.speed_spm:g}",
                t.start_ns,
                "" if t.end_ns is None else t.end_ns,
                t.status,
            ]
        )


def write_markers2d(s: RawSession, out, takes=None, cameras=None) -> None:
    """``take_id,camera,frame,host_ns,marker,x,y`` for the frames of every take (or of
    ``takes``), per camera (or ``cameras``); NaN (not seen) detections are left out."""
    for cam in cameras or ():
        if cam not in s.cameras:
            raise InputError(f"{s.path}: no camera {cam!r} (cameras: {', '.join(s.cameras)})")
    chosen = [s.take(t) for t in takes] if takes else s.takes
    out.write(",".join(HEADERS["markers2d"]) + "\n")
    for t in chosen:
        for cam in cameras or list(s.cameras):
            info = s.cameras[cam]
            ft = s.take_frames(t.take_id, cam)
            if not len(ft):
                continue
            out.write(
                markers2d_csv_rows(
                    t.take_id, cam, info.marker_names, ft.index, ft.host_ns, ft.markers2d
                )
            )


def markers2d_csv_rows(take_id: str, camera: str, marker_names, index, host_ns, xy) -> str:
    """The ``markers2d`` CSV rows (no header) of one take and camera: ``index`` (n,) frame
    numbers, ``host_ns`` (n,), ``xy`` (n, n_markers, 2) px; NaN (not seen) markers left out."""
    n_markers = xy.shape[1]
    seen = ~np.isnan(xy).any(axis=2).ravel()
    frame = np.repeat(index, n_markers)[seen]
    host = np.repeat(host_ns, n_markers)[seen]
    marker = np.tile(np.arange(n_markers), len(index))[seen]
    x = xy[..., 0].ravel()[seen].astype(np.float64)
    y = xy[..., 1].ravel()[seen].astype(np.float64)
    names = [csv_field(m) for m in marker_names]
    prefix = f"{csv_field(take_id)},{csv_field(camera)},"
    buf = io.StringIO()
    for f_, h_, m_, x_, y_ in zip(
        frame.tolist(), host.tolist(), marker.tolist(), x.tolist(), y.tolist()
    ):
        buf.write(f"{prefix}{f_},{h_},{names[m_]},{x_:.4f},{y_:.4f}\n")
    return buf.getvalue()

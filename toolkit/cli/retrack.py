"""``toolkit retrack SESSION --out FILE.csv [--layout DIR] [--camera NAME]...``.

Re-runs the marker tracker on the lossless video a session kept (``[[cameras]] video``), with
the layout and thresholds stored in the session (or the layouts of ``--layout DIR``), and
writes the 2D rows as ``rig export --what markers2d`` writes the live ones. It says, per
camera, how many frames were retracked and on how many the rows equal the live ones.
"""

from __future__ import annotations

import sys
from pathlib import Path

from visemecap.csv_output import open_output
from visemecap.errors import InputError


def register(sub) -> None:
    p = sub.add_parser(
        "retrack",
        description="Track the markers again from the lossless video a raw session kept "
        "(recorded with video = \"ffv1\" or \"ffvhuff\" in [[cameras]]). The video files are "
        "replayed in the order they were written, with the tracking settings stored in the "
        "session, so on the same frames the rows are exactly the live ones; --layout DIR "
        "tracks with DIR/<camera>.layout.toml instead (e.g. after correcting a label). Writes "
        "take_id,camera,frame,host_ns,marker,x,y as `rig export --what markers2d` does and "
        "prints, per camera, the frames retracked and how many equal the live rows.",
    )
    p.add_argument("session", help="raw session file (.h5) with its <session>.video folder")
    p.add_argument("--out", required=True, help="CSV file to write")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--layout", metavar="DIR", help="track with DIR/<camera>.layout.toml")
    p.add_argument(
        "--camera", action="append", metavar="NAME", help="only this camera (repeatable)"
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from visemecap.rig.session_file import RawSession
    from visemecap.toolkit.retrack import compare_with_live, retrack_camera, write_retracked_csv

    with RawSession.open(args.session) as s:
        cameras = args.camera or [c for c in s.cameras if len(s.video_files(c)["path"])]
        if not cameras:
            raise InputError(
                f"{args.session}: no camera kept video; nothing to retrack (record with "
                '`video = "ffv1"` or "ffvhuff" in the [[cameras]] tables)'
            )
        results = []
        for cam in cameras:
            if cam not in s.cameras:
                raise InputError(
                    f"{args.session}: no camera {cam!r} (cameras: {', '.join(s.cameras)})"
                )
            layout = Path(args.layout) / f"{cam}.layout.toml" if args.layout else None
            r = retrack_camera(s, cam, layout)
            results.append(r)
            a = compare_with_live(s, r)
            print(
                f"{cam}: {len(r.index)} frames retracked from {r.files} video file(s); 2D rows "
                f"equal to the live ones on {a.identical} of {a.frames} frames"
                + (f"; {a.live_only} live frames have no video frame" if a.live_only else ""),
                file=sys.stderr,
            )
            for note in r.notes:
                print(f"{cam}: {note}", file=sys.stderr)
        with open_output(args.out, args.force, (args.session,)) as out:
            n = write_retracked_csv(s, results, out)
        print(f"wrote {n} rows to {args.out}", file=sys.stderr)
    return 0

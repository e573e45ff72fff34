"""``toolkit calibration solve|report``: make a camera-model file from board views, inspect one."""

from __future__ import annotations

from pathlib import Path

from . import calibrate


def register(sub) -> None:
    p = sub.add_parser(
        "calibration",
        description="Make a camera-model file (TOML) from views of a calibration board (solve) and "
        "inspect one (report).",
    )
    cmds = p.add_subparsers(dest="calibration_command", metavar="COMMAND")
    calibrate.register(cmds)
    r = cmds.add_parser(
        "report",
        help="errors, per-view table and a coverage image of a calibration",
        description="Print the calibration's RMS reprojection errors (px), each camera's "
        "intrinsics, the pair's baseline and rotation, and one line per view (corners found, "
        "RMS per camera, or why the view "
        "was not used); write a PNG showing where in each image corners were seen.",
    )
    r.add_argument("model", metavar="CALIB.toml", help="camera-model file")
    r.add_argument(
        "--png",
        metavar="FILE",
        help="coverage image to write (default: CALIB.coverage.png beside it)",
    )
    r.set_defaults(func=run_report)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_report(args) -> int:
    from visemecap.calibration.model import load_camera_model
    from visemecap.calibration.report import coverage_png, text_report

    rig = load_camera_model(args.model)
    print(text_report(rig, args.model), end="")
    png = Path(args.png) if args.png else Path(args.model).with_suffix(".coverage.png")
    coverage_png(rig, png)
    print(f"coverage image: {png}")
    return 0

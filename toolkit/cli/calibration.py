"""``toolkit calibration solve|report``: make a camera-model file from board views, inspect one."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from visemecap.errors import UsageError
from visemecap.outputs import check_outputs, is_stdout, output_file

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
        help="coverage image to write, a .png file ('-': standard output; default: "
        "CALIB.coverage.png beside it)",
    )
    r.add_argument("--no-png", action="store_true", help="write no coverage image")
    r.add_argument(
        "--json",
        action="store_true",
        help="print the report as one JSON object (errors, cameras, pair geometry, views)",
    )
    r.set_defaults(func=run_report)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_report(args) -> int:
    from visemecap.calibration.model import load_camera_model
    from visemecap.calibration.report import coverage_png, text_report

    png = None
    if not args.no_png:
        png = Path(args.png) if args.png else Path(args.model).with_suffix(".coverage.png")
        if not is_stdout(png) and png.suffix.lower() != ".png":
            raise UsageError(f"--png {png}: the coverage image is a PNG; name it *.png (or '-')")
        if is_stdout(png) and args.json:
            raise UsageError("--png - and --json both write to standard output; choose one")
        # the image is derived from the model alone: regenerated in place each time
        check_outputs({"--png": png}, (args.model,), force=True)
    rig = load_camera_model(args.model)
    text = sys.stderr if is_stdout(png) else sys.stdout
    if args.json:
        doc = report_dict(rig, args.model)
        doc["coverage_image"] = None if png is None else str(png)
        print(json.dumps(doc, indent=1))
    else:
        print(text_report(rig, args.model), end="", file=text)
    if png is not None:
        with output_file(png, force=True, suffix=".png") as tmp:
            coverage_png(rig, tmp)
        if not args.json:
            print(f"coverage image: {'standard output' if is_stdout(png) else png}", file=text)
    return 0


def report_dict(rig, path) -> dict:
    """What ``report`` prints, as JSON-ready values: the model file, the calibration's
    errors and provenance (its metadata as read from the TOML, views included), each camera
    (size px, model, matrix px, distortions, centre mm) and the first pair's baseline (mm)
    and rotation (degrees)."""
    from visemecap.calibration.model import rotation_angle_deg

    doc = {"model": str(path), "metadata": rig.metadata, "cameras": []}
    for cam in rig.cameras:
        doc["cameras"].append(
            {
                "name": cam.name,
                "size_px": [int(v) for v in cam.size],
                "model": cam.model,
                "matrix_px": cam.matrix.tolist(),
                "distortions": cam.distortions.tolist(),
                "centre_mm": cam.center_mm.tolist(),
                "rms_reprojection_error_px": cam.extra.get("rms_reprojection_error_px"),
            }
        )
    if len(rig.cameras) >= 2:
        R, t = rig.relative_pose(0, 1)
        doc["pair"] = {
            "cameras": [rig.cameras[0].name, rig.cameras[1].name],
            "baseline_mm": float(rig.baseline_mm(0, 1)),
            "rotation_deg": float(rotation_angle_deg(R)),
            "translation_mm": [float(v) for v in t],
        }
    return doc

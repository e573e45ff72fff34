"""``toolkit calibration solve``: stereo calibration from board views (images, videos or a session).

A verb of the ``toolkit calibration`` group (:mod:`.calibration`); ``toolkit calibrate`` is its
old spelling, kept for one release."""

from __future__ import annotations

import argparse
from pathlib import Path

from visemecap.errors import InputError
from visemecap.progress import add_quiet_option, progress


def register(sub) -> None:
    p = sub.add_parser(
        "solve",
        help="calibrate a stereo rig from views of a calibration board",
        description="Detect a calibration board (AprilGrid, ChArUco, chessboard or dot grid, "
        "defined in "
        "a TOML file) in "
        "pairs of views, solve each camera's intrinsics, then the pair's extrinsics with the "
        "intrinsics fixed, optionally refine everything jointly (--refine), and write the camera "
        "model TOML (Anipose layout, mm). Views come from a raw session with stored frames "
        "(--session), two image globs or folders matched by sorted order (--left/--right), or two "
        "video files (--left/--right) paired by frame number, or by capture time with --times. "
        "Failed and rejected views are listed with the reason; see `toolkit calibration report`.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--board",
        required=True,
        metavar="FILE",
        help="board TOML (a path, or a name in configs/boards/, e.g. aprilgrid_6x5_30mm)",
    )
    src = p.add_argument_group("input (either --session, or --left and --right)")
    src.add_argument(
        "--session", metavar="FILE", help="raw session file recorded with the board, frames stored"
    )
    src.add_argument(
        "--left",
        metavar="GLOB|VIDEO",
        help="left camera: image glob (quote it), folder, or video file",
    )
    src.add_argument(
        "--right", metavar="GLOB|VIDEO", help="right camera: image glob, folder, or video file"
    )
    src.add_argument(
        "--times",
        metavar="FILE",
        help="videos: pair frames by capture time from this CSV (header camera,frame,time_s; "
        "camera = left or right, frame = 0-based frame number in that video, time_s = capture "
        "time on a clock both cameras share): each frame with the other camera's nearest frame "
        "within half a frame period",
    )
    src.add_argument(
        "--cameras", metavar="A,B", help="session: the two camera names (default: the first two)"
    )
    src.add_argument(
        "--names",
        metavar="A,B",
        default="left,right",
        help="images/videos: names of the two cameras",
    )
    p.add_argument("--out", required=True, metavar="FILE", help="camera-model TOML to write")
    p.add_argument(
        "--refine",
        action="store_true",
        help="joint bundle adjustment of everything after the stereo solve",
    )
    p.add_argument(
        "--min-views",
        type=int,
        default=10,
        metavar="N",
        help="good views each camera needs (the pair needs max(3, N//2) shared views)",
    )
    p.add_argument(
        "--min-corners", type=int, default=8, metavar="N", help="corners a view needs to be used"
    )
    p.add_argument(
        "--model",
        default="pinhole",
        choices=["pinhole", "fisheye"],
        help="camera model: pinhole with the distortion of --distortion, or fisheye (OpenCV's "
        "cv2.fisheye equidistant model, k1-k4, for lenses of wide field of view)",
    )
    p.add_argument(
        "--distortion",
        default="standard",
        choices=["standard", "rational", "thin-prism", "tilted"],
        help="pinhole distortion model: standard = k1 k2 p1 p2 k3; rational adds k4-k6; "
        "thin-prism adds s1-s4; tilted adds tau_x tau_y",
    )
    p.add_argument(
        "--max-views",
        type=int,
        default=200,
        metavar="N",
        help="videos and sessions: use at most N evenly spaced frame pairs",
    )
    add_quiet_option(p)
    p.set_defaults(func=run)


def _pair(text: str | None, what: str) -> tuple[str, str] | None:
    if text is None:
        return None
    parts = [t.strip() for t in text.split(",") if t.strip()]
    if len(parts) != 2:
        raise InputError(f"{what} must be two names separated by a comma, got {text!r}")
    return parts[0], parts[1]


def open_capture(args):
    """The CaptureInput named by the arguments (InputError on a wrong combination)."""
    from visemecap.calibration import inputs

    if args.session and (args.left or args.right):
        raise InputError("give either --session or --left/--right, not both")
    if args.session and args.times:
        raise InputError("--times is for two videos; a session is already paired by host time")
    if args.session:
        if not Path(args.session).exists():
            raise InputError(f"session file {args.session} not found")
        return inputs.from_session(
            args.session, _pair(args.cameras, "--cameras"), max_views=args.max_views
        )
    if not (args.left and args.right):
        raise InputError(
            "no input: give --session FILE, or both --left and --right (image globs or videos)"
        )
    names = _pair(args.names, "--names")
    if inputs.is_video(args.left) and inputs.is_video(args.right):
        return inputs.from_videos(
            args.left, args.right, names, max_views=args.max_views, times=args.times
        )
    if args.times:
        raise InputError(
            "--times pairs the frames of two videos; --left and --right are not videos"
        )
    if inputs.is_video(args.left) or inputs.is_video(args.right):
        raise InputError("--left and --right must both be videos or both be image globs/folders")
    return inputs.from_globs(args.left, args.right, names)


def run(args) -> int:
    from visemecap import __version__
    from visemecap.calibration.boards import load_board
    from visemecap.calibration.detect import BoardDetector
    from visemecap.calibration.model import save_camera_model
    from visemecap.calibration.report import result_metadata, text_report
    from visemecap.calibration.solve import SolveOptions, calibrate_rig

    if args.min_views < 1 or args.min_corners < 4:
        raise InputError("--min-views must be >= 1 and --min-corners >= 4")
    if args.model == "fisheye" and args.distortion != "standard":
        raise InputError("--distortion is for the pinhole model; a fisheye lens has k1-k4 only")
    board = load_board(args.board)
    capture = open_capture(args)
    if capture.pairing:
        print(capture.pairing)
    detector = BoardDetector(board, args.min_corners)
    views = []
    for pair in progress(
        capture.views(),
        total=capture.n_views,
        desc="detecting board",
        unit="view",
        quiet=args.quiet,
    ):
        views.append([detector.detect(img, src) for img, src in pair])
    if not views:
        raise InputError(f"no views in the input ({capture.description})")
    opts = SolveOptions(
        min_views=args.min_views,
        camera_model=args.model,
        distortion=args.distortion,
        refine=args.refine,
        min_corners=args.min_corners,
    )
    result = calibrate_rig(board, views, capture.names, capture.sizes, opts)
    result.rig.metadata = result_metadata(result, board, capture.description, __version__)
    out = save_camera_model(result.rig, args.out)
    report = text_report(result.rig, out)
    # The summary (head of the report) on stderr; the full table is in `toolkit calibration report`.
    head = report.split("\nviews:")[0]
    print(head.rstrip())
    failed = [v for v in result.views if not all(v.used)]
    if failed:
        print(
            f"{len(failed)} of {len(result.views)} views not fully used; "
            f"`toolkit calibration report {out}` lists "
            "them with the reasons",
        )
    print(f"wrote {out}")
    return 0

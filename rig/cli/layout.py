"""``rig layout``: name the markers each camera sees in a reference frame.

Writes ``DIR/<camera>.layout.toml`` (names, reference positions, LED rectangle, detection
settings), ``DIR/<camera>.layout.png`` (the frame with every name drawn, to check) and
``DIR/<camera>.reference.png`` (the frame itself). ``--edit --out DIR`` corrects names of
layouts without grabbing a new frame.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np


def register(sub) -> None:
    p = sub.add_parser(
        "layout",
        help="name the markers each camera sees (reference frame -> layout files)",
        description="Grab a reference frame from every camera of a rig config (speaker at "
        "rest, eyes open, LED in view), detect the markers and name them: 'face' with the "
        "face model's marker layout, 'generic' as m01, m02, ... in reading order (rows top "
        "to bottom, left to right). Writes DIR/<camera>.layout.toml, DIR/<camera>.layout.png "
        "(check the names on it) and DIR/<camera>.reference.png. A wrong name is fixed "
        "with --edit --out DIR --rename or --swap. Missing markers or an ambiguous match exit 3, "
        "naming the markers.",
    )
    p.add_argument("--config", help="rig config TOML, or a shipped name (required unless --edit)")
    p.add_argument(
        "--camera",
        action="append",
        default=None,
        metavar="URI",
        help="override camera URIs (in order, as rig record --camera)",
    )
    p.add_argument(
        "--template",
        choices=("face", "generic"),
        default="face",
        help="how markers are named (default face)",
    )
    p.add_argument(
        "--calibration",
        type=Path,
        default=None,
        help="camera-model TOML (world = the head frame at rest, mm): face template "
        "projected through each camera; without it a frontal 2D template is fitted",
    )
    p.add_argument(
        "--face-model", default=None, help="face model for --template face (default built in)"
    )
    p.add_argument("--out", required=True, type=Path, help="directory for the layout files")
    p.add_argument(
        "--seconds",
        type=float,
        default=1.5,
        help="how long to watch each camera for the LED's flashes (default 1.5)",
    )
    p.add_argument(
        "--reference",
        type=int,
        default=0,
        metavar="K",
        help="use the K-th frame grabbed as the reference frame (default 0, the first)",
    )
    p.add_argument(
        "--led",
        default="auto",
        metavar="X,Y,W,H",
        help="the LED's rectangle in px, 'auto' (the square that flashes, default) or 'none'",
    )
    p.add_argument(
        "--polarity",
        choices=("bright", "dark"),
        default="bright",
        help="bright markers on a dark background (default) or dark on bright",
    )
    p.add_argument(
        "--roi",
        default=None,
        metavar="X,Y,W,H",
        help="name only the markers inside this rectangle of the reference frame, px "
        "(a cluttered background; tracking follows the named markers anywhere)",
    )
    p.add_argument(
        "--threshold",
        type=int,
        default=None,
        metavar="GREY",
        help="fixed detection threshold 0-255 (default automatic per frame)",
    )
    p.add_argument(
        "--min-area",
        type=int,
        default=3,
        metavar="PX",
        help="smallest marker, pixels above threshold (default 3)",
    )
    p.add_argument(
        "--max-area",
        type=int,
        default=400,
        metavar="PX",
        help="largest marker, pixels above threshold (default 400)",
    )
    p.add_argument(
        "--min-inertia",
        type=float,
        default=0.35,
        metavar="R",
        help="roundness a marker needs, small/large second moment 0-1 (default 0.35; lower "
        "it for markers seen obliquely, which look like ellipses)",
    )
    p.add_argument(
        "--expect",
        type=int,
        default=None,
        metavar="N",
        help="generic: the number of markers there must be (otherwise any number >= 1)",
    )
    p.add_argument(
        "--max-rms",
        type=float,
        default=2.5,
        metavar="PX",
        help="face: largest accepted RMS of the template fit (default 2.5 px)",
    )
    p.add_argument(
        "--rename",
        action="append",
        default=[],
        metavar="[CAM:]OLD=NEW",
        help="rename a marker (repeatable; CAM: limits it to one camera)",
    )
    p.add_argument(
        "--swap",
        action="append",
        default=[],
        metavar="[CAM:]A,B",
        help="exchange the names of two markers (repeatable)",
    )
    p.add_argument(
        "--edit",
        action="store_true",
        help="apply --rename/--swap to the layouts already in --out (no camera is opened)",
    )
    p.add_argument(
        "--console",
        nargs="?",
        const="127.0.0.1:8765",
        default=None,
        metavar="HOST:PORT",
        help="show the labelled reference frames in the browser console and its /prompter "
        "(default address 127.0.0.1:8765) and wait for the operator: next (Enter) writes the "
        "files, redo (r) grabs new reference frames, quit (q) leaves without writing",
    )
    p.add_argument(
        "--console-bind",
        action="store_true",
        help="allow --console on an address other than the loopback (see docs/console.md)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from visemecap.errors import InputError

    fixes = _parse_fixes(args.rename, args.swap)
    if args.edit:
        if not fixes:
            raise InputError("--edit needs at least one --rename or --swap")
        return _edit(args.out, fixes)
    if not args.config:
        raise InputError("rig layout: --config is required (or --edit --out DIR to fix names)")
    from visemecap.rig.config import load_rig_config

    cfg = load_rig_config(args.config).with_overrides(None, args.camera)
    if not cfg.cameras:
        raise InputError(f"{cfg.path}: no [[cameras]]; add some or give --camera URI")
    if args.threshold is not None and not 0 <= args.threshold <= 255:
        raise InputError(f"--threshold {args.threshold}: must be 0-255")
    if not 1 <= args.min_area <= args.max_area:
        raise InputError(
            f"--min-area {args.min_area} / --max-area {args.max_area}: need 1 <= min <= max"
        )
    if not 0 <= args.min_inertia <= 1:
        raise InputError(f"--min-inertia {args.min_inertia}: must be 0-1")
    if args.console is not None:
        from visemecap.rig.console.binding import ConsoleAddress

        where = ConsoleAddress.parse(args.console, allow_remote=args.console_bind)
        return _run_with_console(cfg, args, fixes, where)
    args.out.mkdir(parents=True, exist_ok=True)
    layouts = _label_all(cfg, args, fixes)
    _write_all(args.out, layouts)
    return 0


def _label_all(cfg, args, fixes, show=None):
    """``[(layout, reference frame)]`` for every camera of ``cfg`` (raises InputError when
    one can not be labelled). ``show``: a :class:`_ConsoleView` the frames go to."""
    from visemecap.errors import InputError

    for fix in fixes:
        fix[3] = False
    layouts = []
    for cam in cfg.cameras:
        frames, uri = _grab(cam, args.seconds, show)
        if not 0 <= args.reference < len(frames):
            raise InputError(
                f"camera {cam.name}: --reference {args.reference}, but only {len(frames)} "
                "frames were grabbed"
            )
        layout = make_layout(cam.name, uri, frames, args.reference, args)
        layout = _apply_fixes(layout, fixes)
        layouts.append((layout, frames[args.reference]))
        if show is not None:
            show.labelled(layout, frames[args.reference])
    # everything labelled before anything is written: no half-made set of layouts
    unused = [f for f in fixes if not f[3]]
    if unused:
        raise InputError(f"no camera has the marker(s) of {', '.join(f[4] for f in unused)}")
    return layouts


def _write_all(directory: Path, layouts) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    for layout, image in layouts:
        paths = _write(directory, layout, image)
        print(_summary(layout, paths[0]))


# --- the console: the labelled reference frames in the browser -----------------------------

GRABBING = "reference frame: hold still, face at rest, eyes open"
CHECK = (
    "check every name on the frames: next writes the layout files, redo grabs new "
    "reference frames, quit leaves without writing"
)


class _ConsoleView:
    """What ``rig layout`` shows on the console: the frames as they are grabbed, then each
    camera's reference frame with every marker's name."""

    def __init__(self, feed):
        self.feed, self.shown = feed, 0

    def frame(self, camera: str, image) -> None:
        if camera not in self.feed.cameras:
            self.feed.add_camera(camera, image.shape[1], image.shape[0], [])
        self.shown += 1
        self.feed.show_still(camera, self.shown, image, np.zeros((0, 2)))

    def labelled(self, layout, image) -> None:
        self.feed.add_camera(layout.camera, image.shape[1], image.shape[0], layout.names)
        self.shown += 1
        self.feed.show_still(layout.camera, self.shown, image, layout.xy)

    def grabbing(self) -> None:
        self.feed.cameras.clear()
        self.feed.show_layout("grabbing", GRABBING)


def _run_with_console(cfg, args, fixes, where) -> int:
    """Label, show the result on the console and do what the operator answers (next, redo
    or quit, from the page or the terminal)."""
    import sys

    from visemecap.errors import InputError
    from visemecap.rig.console.binding import is_loopback
    from visemecap.rig.console.feed import ConsoleFeed
    from visemecap.rig.console.server import ConsoleServer
    from visemecap.rig.takes import Operator

    feed = ConsoleFeed()
    operator = Operator(sys.stdin)
    feed.on_control = operator.push
    view = _ConsoleView(feed)
    with ConsoleServer(feed, where) as server:
        if not is_loopback(where.host):
            print(
                f"rig layout: WARNING: the console listens on {where.host}:{server.port}, "
                "reachable from other machines: anyone who reaches it sees the cameras",
                file=sys.stderr,
            )
        print(
            f"console: {server.url}  (prompter: {server.prompter_url})",
            file=sys.stderr,
            flush=True,
        )
        while True:
            view.grabbing()
            try:
                layouts, error = _label_all(cfg, args, fixes, view), None
                feed.show_layout("labelled", CHECK)
            except InputError as exc:
                layouts, error = None, exc
                feed.show_layout("failed", f"{exc}. Fix it, then redo; quit leaves")
            print(
                f"rig layout: {'labelled' if error is None else 'FAILED: ' + str(error)}; see "
                "the console. Enter/n writes the layout files, r grabs new reference frames, "
                "q quits",
                file=sys.stderr,
                flush=True,
            )
            answer = _answer(operator, can_accept=error is None)
            if answer == "redo":
                continue
            if answer == "next":
                _write_all(args.out, layouts)
                feed.show_layout("written", f"layout files written to {args.out}")
                feed.end("written")
                return 0
            feed.end("quit")
            if error is not None:
                raise error
            print("rig layout: quit; no layout file written", file=sys.stderr)
            return 1


def _answer(operator, can_accept: bool) -> str:
    """The operator's next answer that means something here: next (when there is something
    to accept), redo or quit (end of input on the terminal counts as quit)."""
    import sys

    while True:
        cmd = operator.get(timeout_s=0.5)
        if cmd is None:
            continue
        if cmd in ("quit", "eof"):
            return "quit"
        if cmd == "redo" or (cmd == "next" and can_accept):
            return cmd
        why = "nothing to accept: redo or quit" if cmd == "next" else "next, redo or quit"
        print(f"rig layout: {cmd!r} does nothing here ({why})", file=sys.stderr, flush=True)


# --- grabbing and labelling -----------------------------------------------------------------


def _grab(cam, seconds: float, show=None):
    """Frames ``(n, h, w)`` uint8 from ``cam`` over ``seconds`` (or to the end of a file);
    every tenth also to ``show`` (the console), as they come."""
    from visemecap.errors import DeviceError
    from visemecap.rig.frames import EndOfStream, open_source

    src = open_source(cam.uri, cam.name)
    n_want = max(1, int(round(seconds * float(src.nominal_fps))))
    frames = []
    src.open()
    try:
        deadline = time.monotonic() + seconds + 5.0
        while len(frames) < n_want and time.monotonic() < deadline:
            try:
                rec = src.read(timeout_s=1.0)
            except EndOfStream:
                break
            if rec is not None:
                frames.append(np.array(rec.image))
                if show is not None and len(frames) % 10 == 1:
                    show.frame(cam.name, frames[-1])
    finally:
        src.close()
    if not frames:
        raise DeviceError(f"camera {cam.name}: no frame arrived from {cam.uri}")
    return np.stack(frames), cam.uri


def _led_roi(frames: np.ndarray, spec: str, name: str):
    from visemecap.rig.tracking.led import flash_onsets, led_brightness, locate_led

    if spec == "none":
        return None
    if spec != "auto":
        return _rect(spec, "--led", "'auto' or 'none'")
    if len(frames) < 3:
        return None
    roi = locate_led(frames)
    trace = np.array([led_brightness(f, roi) for f in frames])
    # a lit LED fills its square; a moving marker changes a 12 px square by far less
    t = np.arange(len(trace), dtype=np.int64) * 1_000_000
    if trace.max() - trace.min() < 40 or not len(flash_onsets(t, trace, min_interval_s=0).onset_ns):
        print(
            f"rig layout: camera {name}: no LED flash seen; the layout has no LED (give "
            "--led X,Y,W,H, or watch longer with --seconds, if the LED is in view)"
        )
        return None
    return roi


def _rect(spec: str, option: str, alternatives: str = "") -> tuple[int, int, int, int]:
    from visemecap.errors import InputError

    try:
        roi = tuple(int(v) for v in spec.split(","))
    except ValueError:
        roi = ()
    if len(roi) != 4 or roi[2] <= 0 or roi[3] <= 0:
        alt = f", {alternatives}" if alternatives else ""
        raise InputError(f"{option} {spec!r}: expected X,Y,W,H in px{alt}")
    return roi


def make_layout(name: str, uri: str, frames: np.ndarray, reference: int, args):
    """Detect and name the markers of ``frames[reference]`` (see ``rig layout --help``)."""
    from visemecap.errors import InputError
    from visemecap.rig.tracking.detect import DetectParams, detect_markers
    from visemecap.rig.tracking.marker_layout import MarkerLayout, generic_names, reading_order

    image = frames[reference]
    led = _led_roi(frames, args.led, name)
    params = DetectParams(
        threshold=args.threshold,
        min_area=args.min_area,
        max_area=args.max_area,
        min_inertia=args.min_inertia,
        exclude=[led] if led else [],
    )
    layout = MarkerLayout(
        name,
        image.shape[1],
        image.shape[0],
        args.template,
        [],
        np.zeros((0, 2)),
        led,
        args.polarity,
        params,
        source=uri,
        reference_frame=reference,
    )
    roi = _rect(args.roi, "--roi") if args.roi else None
    det = detect_markers(layout.prepare_image(image), params, roi)
    layout.reference_threshold = det.threshold
    if len(det.xy) == 0:
        hint = (
            "the automatic threshold is above white: the background is bright or cluttered; "
            "give --threshold GREY (between the background and the markers)"
            if det.threshold >= 250
            else "check exposure, focus and --polarity"
        )
        raise InputError(
            f"camera {name}: no {args.polarity} markers found in the reference frame "
            f"(threshold {det.threshold:.0f}, {det.n_rejected} blobs rejected for size or "
            f"shape); {hint}"
        )
    if args.template == "generic":
        if args.expect is not None and len(det.xy) != args.expect:
            raise InputError(
                f"camera {name}: {len(det.xy)} markers found, --expect {args.expect}; check "
                "every marker is in view and lit, and no reflection looks like one"
            )
        order = reading_order(det.xy)
        layout.names, layout.xy = generic_names(len(order)), det.xy[order]
        return layout
    names, template, depth = _face_template(name, args)
    from visemecap.rig.tracking.layout import label_reference, refine_with_depth

    match = label_reference(det.xy, template, min_fraction=0.5)
    if depth is not None:
        match = refine_with_depth(det.xy, template, depth, match)
    missing = [n for n, ok in zip(names, match.detection_index >= 0) if not ok]
    if missing:
        raise InputError(
            f"camera {name}: marker(s) {', '.join(missing)} not found in the reference frame "
            f"({match.n_matched} of {len(names)} matched, {len(det.xy)} blobs); check they "
            "are in view and lit"
        )
    if match.rms_px > args.max_rms:
        raise InputError(
            f"camera {name}: the face layout fits the reference frame only to "
            f"{match.rms_px:.1f} px RMS (--max-rms {args.max_rms:g}): the match is ambiguous; "
            "take a frame with the face at rest and frontal, or give --calibration"
        )
    layout.names, layout.xy = list(names), match.xy
    return layout


def _face_template(name: str, args):
    from visemecap.errors import InputError
    from visemecap.face_model import load_face_model
    from visemecap.rig.tracking.marker_layout import face_template_2d

    model = load_face_model(args.face_model)
    world = model.markers_from_vertices(model.neutral)
    if args.calibration is None:
        return list(model.marker_names), face_template_2d(world), world
    from visemecap.calibration.model import load_camera_model
    from visemecap.rig.tracking.layout import template_from_points

    try:
        camera = load_camera_model(args.calibration).camera(name)
    except KeyError as exc:
        raise InputError(f"--calibration {args.calibration}: {exc.args[0]}") from None
    return list(model.marker_names), template_from_points(world, camera), None


# --- fixing names ---------------------------------------------------------------------------


def _parse_fixes(renames, swaps) -> list[list]:
    """``[kind, camera or None, (a, b), used, text]`` per --rename / --swap."""
    from visemecap.errors import InputError

    out = []
    for kind, items, sep in (("rename", renames, "="), ("swap", swaps, ",")):
        for text in items:
            cam, _, rest = text.rpartition(":")
            a, s, b = rest.partition(sep)
            if not s or not a or not b or a == b:
                raise InputError(
                    f"--{kind} {text!r}: expected [CAMERA:]{'OLD=NEW' if sep == '=' else 'A,B'}"
                )
            out.append([kind, cam or None, (a.strip(), b.strip()), False, text])
    return out


def _apply_fixes(layout, fixes):
    """``layout`` with the fixes that concern it; marks each fix used. A fix without a
    camera skips layouts that lack its names (fixes no layout used are reported by the
    caller); one naming this camera must apply."""
    for fix in fixes:
        kind, cam, (a, b), _, _ = fix
        if cam is not None and cam != layout.camera:
            continue
        present = a in layout.names and (kind == "rename" or b in layout.names)
        if not present and cam is None:
            continue
        layout = layout.renamed({a: b}) if kind == "rename" else layout.swapped(a, b)
        fix[3] = True
    return layout


def _edit(directory: Path, fixes) -> int:
    import cv2

    from visemecap.errors import InputError
    from visemecap.rig.tracking.marker_layout import load_layout

    files = sorted(directory.glob("*.layout.toml"))
    if not files:
        raise InputError(f"--edit {directory}: no *.layout.toml there; make them with rig layout")
    edited = []
    for f in files:
        layout = load_layout(f)
        fixed = _apply_fixes(layout, fixes)
        ref = directory / f"{layout.camera}.reference.png"
        image = cv2.imread(str(ref), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise InputError(f"--edit: {ref} is missing; run rig layout again for this camera")
        edited.append((fixed, image))
    unused = [f for f in fixes if not f[3]]
    if unused:
        raise InputError(f"no layout has the marker(s) of {', '.join(f[4] for f in unused)}")
    for layout, image in edited:
        paths = _write(directory, layout, image)
        print(_summary(layout, paths[0]))
    return 0


def _write(directory: Path, layout, image):
    import cv2

    from visemecap.errors import DeviceError
    from visemecap.rig.tracking.marker_layout import draw_layout, layout_paths, save_layout

    toml_path, png_path, ref_path = layout_paths(directory, layout.camera)
    for path, img in ((ref_path, image), (png_path, draw_layout(image, layout))):
        if not cv2.imwrite(str(path), img):
            raise DeviceError(f"cannot write {path}")
    save_layout(layout, toml_path)
    return toml_path, png_path, ref_path


def _summary(layout, path) -> str:
    led = "no LED" if layout.led_roi is None else "LED at {},{} {}x{}".format(*layout.led_roi)
    return (
        f"{layout.camera}: {len(layout.names)} markers ({layout.template}), {led}, threshold "
        f"{layout.reference_threshold:.0f} -> {path}"
    )

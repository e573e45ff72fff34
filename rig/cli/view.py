"""``rig view SESSION --take ID --out take.webm``: a take's frames with the tracked markers.

For operators checking a take: the stored raw frames (or, when frames were not stored, a
dark canvas with each marker's recent track) with every tracked marker drawn, its label
optionally, the frame number and the time into the take. Cameras are placed side by side,
each row of the video being one frame of the first camera and the nearest-in-time frame of
the others. Played back slowed down (``--speed``, default 0.1: 300 fps shown at 30 fps).
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import cv2
import numpy as np

from visemecap.atomic import atomic_path
from visemecap.errors import InputError, UsageError
from visemecap.outputs import is_stdout
from visemecap.progress import add_quiet_option, progress
from visemecap.rig.session_file import RawSession
from visemecap.rig.video_encoder import VideoEncoder, video_format

_CHUNK = 240  # frames read at a time (bounded memory on long takes)
_TRAIL = 30  # frames of track drawn when there are no images


def register(sub) -> None:
    p = sub.add_parser(
        "view",
        description="Render one take of a raw session to a video for checking: the "
        "stored frames with every tracked 2D marker drawn (or the markers' tracks "
        "on a dark canvas when frames were not stored), cameras side by side, "
        "with frame number and time into the take.",
    )
    p.add_argument("session", help="raw session file (.h5)")
    p.add_argument(
        "--take",
        required=True,
        help="take id (see `rig inspect SESSION --takes`); without its attempt (vcv-aBa-r01) "
        "the latest complete attempt",
    )
    p.add_argument(
        "--out",
        required=True,
        help="video to write: .webm (VP9) or .mp4 (H.264) play in a web browser; .mkv is "
        "lossless FFV1",
    )
    p.add_argument(
        "--camera", action="append", help="only this camera (repeat for several; default: all)"
    )
    p.add_argument(
        "--speed",
        type=float,
        default=0.1,
        help="playback speed relative to real time (default 0.1)",
    )
    p.add_argument("--labels", action="store_true", help="write each marker's name beside it")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    add_quiet_option(p)
    p.set_defaults(func=run)


def _colours(n: int) -> list[tuple[int, int, int]]:
    hsv = np.stack([np.linspace(0, 179, n, endpoint=False), np.full(n, 200), np.full(n, 255)], 1)
    bgr = cv2.cvtColor(hsv.astype(np.uint8)[None], cv2.COLOR_HSV2BGR)[0]
    return [tuple(int(c) for c in x) for x in bgr]


def _image_rows(s: RawSession, camera: str, start_ns: int, end_ns: int) -> tuple[int, int]:
    """Rows [lo, hi) of the camera's stored images inside the window (bisection: the image
    table is appended in time order within a session)."""
    n = s.cameras[camera].n_images

    def first_at_or_after(t):
        lo, hi = 0, n
        while lo < hi:
            mid = (lo + hi) // 2
            if s.images(camera, slice(mid, mid + 1)).host_ns[0] < t:
                lo = mid + 1
            else:
                hi = mid
        return lo

    return first_at_or_after(start_ns), first_at_or_after(end_ns + 1)


def draw(canvas: np.ndarray, xy: np.ndarray, colours, names=None, trail=None) -> None:
    """Draw markers ``xy`` (n_markers, 2) px (NaN skipped) on a BGR canvas, in place."""
    if trail is not None:
        for m in range(trail.shape[1]):
            pts = trail[:, m]
            pts = pts[np.isfinite(pts).all(axis=1)]
            if len(pts) > 1:
                cv2.polylines(
                    canvas,
                    [np.round(pts * 16).astype(np.int32)],
                    False,
                    colours[m],
                    1,
                    cv2.LINE_AA,
                    shift=4,
                )
    for m, (x, y) in enumerate(xy):
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        centre = (int(round(x * 16)), int(round(y * 16)))
        cv2.circle(canvas, centre, 6 * 16, colours[m], 1, cv2.LINE_AA, shift=4)
        if names is not None:
            cv2.putText(
                canvas,
                names[m],
                (int(x) + 7, int(y) - 4),
                cv2.FONT_HERSHEY_PLAIN,
                0.7,
                colours[m],
                1,
                cv2.LINE_AA,
            )


def run(args) -> int:
    if is_stdout(args.out):
        raise UsageError("--out -: a video is written to a file (.webm, .mp4 or .mkv), not stdout")
    out = Path(args.out)
    if out.exists() and not args.force:
        raise InputError(f"{out} exists; choose another --out or pass --force")
    if not args.speed > 0:
        raise InputError(f"--speed must be positive, got {args.speed}")
    fmt = video_format(out)  # an unknown suffix is refused before any work
    with RawSession.open(args.session) as s, _written(out, args.force) as tmp:
        take = s.take(args.take)
        args.take = take.take_id  # an id without its attempt names the latest one
        start, end, _seg = s.take_window(args.take)
        if not s.cameras:
            raise InputError(
                f"{args.session}: the session has no cameras (no 2D data recorded); "
                f"there is nothing to show"
            )
        cams = args.camera or list(s.cameras)
        for c in cams:
            if c not in s.cameras:
                raise InputError(
                    f"{args.session}: no camera {c!r} (cameras: {', '.join(s.cameras)})"
                )
        tables = {c: s.take_frames(args.take, c) for c in cams}
        if not len(tables[cams[0]]):
            raise InputError(f"take {args.take} has no frames from camera {cams[0]!r}")
        end = end if end is not None else int(tables[cams[0]].host_ns[-1])
        infos = {c: s.cameras[c] for c in cams}
        fps = infos[cams[0]].nominal_fps * args.speed
        size = (sum(infos[c].width for c in cams), max(infos[c].height for c in cams))
        encoder = VideoEncoder(tmp, fps, size, fmt)
        stored = {c: infos[c].store_frames and infos[c].n_images > 0 for c in cams}
        rows = {c: _image_rows(s, c, start, end) for c in cams if stored[c]}
        colours = {c: _colours(len(infos[c].marker_names)) for c in cams}
        ref = tables[cams[0]]
        # for every reference frame, the nearest-in-time frame of each camera
        near = {c: _nearest(tables[c].host_ns, ref.host_ns) for c in cams}
        cache: dict[str, ImageCache] = {}
        try:
            for i in progress(
                range(len(ref)),
                desc=f"rig view {args.take}",
                unit="frame",
                quiet=args.quiet,
            ):
                canvas = np.zeros((size[1], size[0], 3), np.uint8)
                x0 = 0
                for c in cams:
                    t = tables[c]
                    j = near[c][i]
                    info = infos[c]
                    view = canvas[: info.height, x0 : x0 + info.width]
                    trail = None
                    if stored[c]:
                        img = _image_at(s, c, rows[c], int(t.host_ns[j]), cache)
                        if img is not None:
                            view[:] = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
                    else:
                        trail = t.markers2d[max(j - _TRAIL, 0) : j + 1]
                    draw(
                        view,
                        t.markers2d[j],
                        colours[c],
                        info.marker_names if args.labels else None,
                        trail,
                    )
                    cv2.putText(
                        view,
                        f"{c} frame {t.index[j]}  {(t.host_ns[j] - take.start_ns) / 1e9:.3f} s",
                        (6, 14),
                        cv2.FONT_HERSHEY_PLAIN,
                        0.9,
                        (255, 255, 255),
                        1,
                        cv2.LINE_AA,
                    )
                    x0 += info.width
                encoder.write(canvas)
        finally:
            encoder.close()
    print(
        f"wrote {out}: {len(ref)} frames of take {args.take}, cameras {', '.join(cams)}, "
        f"{fps:g} fps"
    )
    return 0


@contextlib.contextmanager
def _written(out: Path, force: bool):
    """A temporary path that becomes ``out`` once the video is complete (a crash or an error
    leaves no half-written video)."""
    try:
        with atomic_path(out, overwrite=force, fsync=False) as tmp:
            yield tmp
    except FileExistsError:
        raise InputError(f"{out}: appeared while rendering; not replaced (pass --force)") from None


def _nearest(times: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Index into sorted ``times`` (n,) of the element nearest to each of ``at`` (m,)."""
    if len(times) == 1:
        return np.zeros(len(at), np.int64)
    j = np.clip(np.searchsorted(times, at), 1, len(times) - 1)
    return np.where(at - times[j - 1] <= times[j] - at, j - 1, j)


class ImageCache:
    """A chunk of stored images: ``first`` row, ``host_ns``, ``images``."""

    def __init__(self, first: int, host_ns: np.ndarray, images: np.ndarray):
        self.first, self.host_ns, self.images = first, host_ns, images


def _image_at(
    s: RawSession, camera: str, rows: tuple[int, int], host_ns: int, cache
) -> np.ndarray | None:
    """The stored image with exactly this timestamp, reading the table in chunks."""
    lo, hi = rows
    ch = cache.get(camera)
    if ch is None or not (ch.host_ns[0] <= host_ns <= ch.host_ns[-1]):
        start = ch.first + len(ch.host_ns) if ch is not None and host_ns > ch.host_ns[-1] else lo
        while start < hi:
            t = s.images(camera, slice(start, min(start + _CHUNK, hi)))
            if len(t.host_ns) and t.host_ns[-1] >= host_ns:
                ch = cache[camera] = ImageCache(start, t.host_ns, t.images)
                break
            start += _CHUNK
        else:
            return None
    k = int(np.searchsorted(ch.host_ns, host_ns))
    if k < len(ch.host_ns) and ch.host_ns[k] == host_ns:
        return ch.images[k]
    return None  # this frame was not stored (every Nth frame stored)

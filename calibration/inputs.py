"""Where calibration images come from: two image globs, two video files, or a raw session.

Two videos are paired by frame number, or by capture time with a timestamps file
(:func:`read_times`, :func:`pair_by_time`).

Each input yields *views*: one grey image per camera, taken at the same moment, with a
source label for the report. Every problem with the input is an InputError saying what was
wrong and what to do: counts that differ, image sizes that change, unreadable files.
"""

from __future__ import annotations

import csv
import glob as _glob
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from visemecap.errors import InputError

IMAGE_EXTENSIONS = (
    ".png",
    ".pgm",
    ".pnm",
    ".ppm",
    ".bmp",
    ".tif",
    ".tiff",
    ".jpg",
    ".jpeg",
    ".webp",
)
VIDEO_EXTENSIONS = (".mkv", ".avi", ".mp4", ".mov", ".webm", ".m4v", ".mpg", ".mpeg", ".nut")

#: One view: per camera (image (h, w) uint8, source label).
View = list[tuple[np.ndarray, str]]


@dataclass
class CaptureInput:
    """A calibration capture: camera ``names``, image ``sizes`` ``(width, height)``,
    ``n_views`` (views that :meth:`views` will yield), ``description`` (stored in the result)."""

    names: list[str]
    sizes: list[tuple[int, int]]
    n_views: int
    description: str
    _views: Callable[[], Iterator[View]] = field(repr=False)
    pairing: str = ""  # how frames were paired, for the report ("" = by order)

    def views(self) -> Iterator[View]:
        return self._views()


def read_gray(path: str | Path) -> np.ndarray:
    """Read an image file as (h, w) uint8 grey; InputError if it cannot be decoded."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(
            f"unreadable image {path}: OpenCV cannot decode it (corrupt, empty or not an image); "
            "remove it or replace it"
        )
    return img


def expand_images(pattern: str) -> list[Path]:
    """Sorted image files of a glob pattern or a folder."""
    p = Path(pattern)
    if p.is_dir():
        files = [f for f in p.iterdir() if f.suffix.lower() in IMAGE_EXTENSIONS]
    else:
        files = [Path(f) for f in _glob.glob(pattern) if Path(f).is_file()]
    return sorted(files)


def from_globs(left: str, right: str, names: tuple[str, str] = ("left", "right")) -> CaptureInput:
    """Pairs of images matched by sorted file name order.

    Raises InputError when a pattern matches nothing, the counts differ, or an image is
    unreadable or of a different size than the first image of its camera."""
    files = [expand_images(left), expand_images(right)]
    for pat, f, n in zip((left, right), files, names):
        if not f:
            raise InputError(
                f"--{n} {pat}: no image files match (use a glob such as 'calib/left/*.png' "
                "in quotes, or a folder)"
            )
    if len(files[0]) != len(files[1]):
        raise InputError(
            f"image counts differ: --left {left} has {len(files[0])} images, --right {right} has "
            f"{len(files[1])}; pairs are matched by sorted order, so both must hold the same views"
        )
    first = [read_gray(f[0]) for f in files]
    sizes = [(im.shape[1], im.shape[0]) for im in first]

    def views():
        for a, b in zip(*files):
            pair = []
            for path, size, n in zip((a, b), sizes, names):
                img = read_gray(path)
                if (img.shape[1], img.shape[0]) != size:
                    raise InputError(
                        f"image sizes differ in camera {n}: {path} is "
                        f"{img.shape[1]}x{img.shape[0]}, the first image is "
                        f"{size[0]}x{size[1]}; every image of a camera must have "
                        "the same size"
                    )
                pair.append((img, str(path)))
            yield pair

    return CaptureInput(
        list(names), sizes, len(files[0]), f"images: left {left!r}, right {right!r}", views
    )


def is_video(path: str) -> bool:
    p = Path(path)
    return p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS


TIMES_HEADER = ("camera", "frame", "time_s")


@dataclass
class TimePairing:
    """Frames of two cameras paired by capture time.

    Attributes
    ----------
    frames : (n_pairs, 2) int64
        Frame numbers (0-based, in each camera's video) of each pair, in time order.
    dt_s : (n_pairs,) float64
        Right minus left capture time of each pair, s.
    unpaired : (int, int)
        Frames of each camera that found no partner.
    tolerance_s : float
        Largest time difference accepted: half the longer of the two frame periods, s.
    """

    frames: np.ndarray
    dt_s: np.ndarray
    unpaired: tuple[int, int]
    tolerance_s: float

    def describe(self, names=("left", "right")) -> str:
        return (
            f"{len(self.frames)} pairs made by capture time "
            f"(within {self.tolerance_s * 1e3:.1f} ms); "
            f"frames with no partner: {self.unpaired[0]} of {names[0]}, "
            f"{self.unpaired[1]} of {names[1]}"
        )


def read_times(path: str | Path, names: tuple[str, str] = ("left", "right")) -> list[dict]:
    """Read a timestamps CSV with the header ``camera,frame,time_s``.

    ``camera`` is ``left`` or ``right`` (or the two camera names), ``frame`` the 0-based frame
    number in that camera's video, ``time_s`` its capture time in seconds on a clock both
    cameras share. Returns, per camera, ``{frame: time_s}``. InputError names the line of
    any problem (missing or other header, unknown camera, bad number, frame listed twice)."""
    roles = {"left": 0, "right": 1, names[0]: 0, names[1]: 1}
    out: list[dict] = [{}, {}]
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise InputError(f"--times {path}: file not found") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"--times {path}: not a readable CSV file ({exc})") from None
    if not rows or tuple(c.strip() for c in rows[0]) != TIMES_HEADER:
        raise InputError(
            f"--times {path}: the first line must be the header {','.join(TIMES_HEADER)}, "
            f"got {','.join(rows[0]) if rows else 'an empty file'}"
        )
    for n, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != 3:
            raise InputError(f"--times {path} line {n}: expected 3 fields, got {len(row)}")
        cam, frame, t = (c.strip() for c in row)
        if cam not in roles:
            raise InputError(
                f"--times {path} line {n}: camera {cam!r} is neither left nor right "
                f"(nor {names[0]}/{names[1]})"
            )
        try:
            k, ts = int(frame), float(t)
        except ValueError:
            raise InputError(
                f"--times {path} line {n}: frame must be an integer and time_s a number, "
                f"got {frame!r}, {t!r}"
            ) from None
        if k < 0 or not math.isfinite(ts):
            raise InputError(f"--times {path} line {n}: frame must be >= 0 and time_s finite")
        if k in out[roles[cam]]:
            raise InputError(f"--times {path} line {n}: frame {k} of {cam} listed twice")
        out[roles[cam]][k] = ts
    for k, name in enumerate(names):
        if len(out[k]) < 2:
            raise InputError(
                f"--times {path}: {name} has {len(out[k])} timed frame(s), need at least 2"
            )
    return out


def pair_by_time(times: list[dict]) -> TimePairing:
    """Pair each frame with the other camera's nearest frame in time when each is the other's
    nearest (so no frame is used twice when the rates differ) and they lie within half a
    frame period (the longer camera's median period)."""
    f = [np.array(sorted(t, key=t.get), dtype=np.int64) for t in times]
    t = [np.array([times[k][i] for i in f[k]], dtype=np.float64) for k in range(2)]
    tol = 0.5 * max(float(np.median(np.diff(tk))) for tk in t)

    def nearest(a, b):  # index into b of the nearest time to each of a
        j = np.clip(np.searchsorted(b, a), 1, len(b) - 1)
        return np.where(np.abs(b[j - 1] - a) <= np.abs(b[j] - a), j - 1, j)

    n01, n10 = nearest(t[0], t[1]), nearest(t[1], t[0])
    i = np.arange(len(t[0]))
    ok = (n10[n01] == i) & (np.abs(t[1][n01] - t[0]) <= tol)
    a, b = i[ok], n01[ok]
    frames = np.stack([f[0][a], f[1][b]], axis=1)
    return TimePairing(frames, t[1][b] - t[0][a], (len(f[0]) - ok.sum(), len(f[1]) - ok.sum()), tol)


class _FrameReader:
    """Frames of a video by number, reading forward (seeking back only when asked to)."""

    def __init__(self, path: str):
        self.path = path
        self.cap = cv2.VideoCapture(str(path))
        self.pos = 0  # number of the next frame read() returns

    def get(self, k: int) -> np.ndarray:
        if k < self.pos:
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, k)
            self.pos = k
        while self.pos < k:
            if not self.cap.grab():
                break
            self.pos += 1
        ok, img = self.cap.read() if self.pos == k else (False, None)
        if not ok:
            raise InputError(
                f"video {self.path} has no frame {k}, which the timestamps file lists; "
                "check that the file belongs to these videos"
            )
        self.pos += 1
        return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)

    def close(self):
        self.cap.release()


def from_videos(
    left: str,
    right: str,
    names: tuple[str, str] = ("left", "right"),
    max_views: int = 200,
    times: str | Path | None = None,
) -> CaptureInput:
    """Frames of two videos, every ``step``-th pair so that at most ``max_views`` views are
    used: paired by frame number, or with ``times`` (a CSV, see :func:`read_times`) by
    capture time (:func:`pair_by_time`). InputError if a video cannot be opened, frame
    counts differ when pairing by number, or frame sizes differ within a video."""
    caps = []
    for path in (left, right):
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise InputError(
                f"cannot open video {path}: OpenCV could not decode it "
                "(missing codec or corrupt file)"
            )
        caps.append(cap)
    counts = [int(c.get(cv2.CAP_PROP_FRAME_COUNT)) for c in caps]
    sizes = [
        (int(c.get(cv2.CAP_PROP_FRAME_WIDTH)), int(c.get(cv2.CAP_PROP_FRAME_HEIGHT))) for c in caps
    ]
    for c in caps:
        c.release()
    if times is not None:
        return _videos_by_time(left, right, names, max_views, times, sizes)
    if min(counts) > 0 and counts[0] != counts[1]:
        raise InputError(
            f"frame counts differ: {left} has {counts[0]} frames, {right} has {counts[1]}; "
            "frames are paired by number, so the videos must be cut to the same frames, or "
            "give their capture times with --times FILE (CSV camera,frame,time_s), or record "
            "a session and use --session"
        )
    n = max(counts[0], 0)
    step = max(1, math.ceil(n / max_views)) if n else 1

    def views():
        vc = [cv2.VideoCapture(str(p)) for p in (left, right)]
        try:
            i = 0
            while True:
                frames = [c.read() for c in vc]
                ok = [f[0] for f in frames]
                if not any(ok):
                    return
                if not all(ok):
                    short = (left, right)[ok.index(False)]
                    raise InputError(
                        f"video {short} ended at frame {i} before the other one; "
                        "frames are paired by number, so both videos must have the same "
                        "number of frames"
                    )
                if i % step == 0:
                    pair = []
                    for (_, img), path, size in zip(frames, (left, right), sizes):
                        g = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                        _check_size(g, path, i, size)
                        pair.append((g, f"{path}#{i}"))
                    yield pair
                i += 1
        finally:
            for c in vc:
                c.release()

    n_views = (n + step - 1) // step if n else 0
    return CaptureInput(
        list(names),
        sizes,
        n_views,
        f"videos: left {left!r}, right {right!r}, every {step} frame(s)",
        views,
    )


def _check_size(g: np.ndarray, path: str, i: int, size: tuple[int, int]) -> None:
    if (g.shape[1], g.shape[0]) != size:
        raise InputError(
            f"frame {i} of {path} is {g.shape[1]}x{g.shape[0]}, expected {size[0]}x{size[1]}"
        )


def _videos_by_time(left, right, names, max_views, times, sizes) -> CaptureInput:
    pairing = pair_by_time(read_times(times, names))
    if len(pairing.frames) == 0:
        raise InputError(
            f"--times {times}: no frame of {names[0]} lies within half a frame period "
            f"({pairing.tolerance_s * 1e3:.1f} ms) of a frame of {names[1]}; check that both "
            "cameras' times are on the same clock and in seconds"
        )
    step = max(1, math.ceil(len(pairing.frames) / max_views))
    chosen = pairing.frames[::step]

    def views():
        readers = [_FrameReader(left), _FrameReader(right)]
        try:
            for fr in chosen:
                pair = []
                for r, k, size in zip(readers, fr, sizes):
                    g = r.get(int(k))
                    _check_size(g, r.path, int(k), size)
                    pair.append((g, f"{r.path}#{int(k)}"))
                yield pair
        finally:
            for r in readers:
                r.close()

    text = pairing.describe(names)
    return CaptureInput(
        list(names),
        sizes,
        len(chosen),
        f"videos: left {left!r}, right {right!r}, paired by time ({times!s}): {text}, "
        f"every {step} pair(s)",
        views,
        text,
    )


def from_session(
    path: str, cameras: tuple[str, str] | None = None, max_views: int = 200, chunk: int = 64
) -> CaptureInput:
    """Stored frames of a raw session (``rig record`` with frames stored), paired by time.

    Each frame of the first camera is paired with the second camera's frame nearest in host
    time, if it lies within half a frame period (free-running cameras are not in step).
    InputError if the file is not a readable session, lacks two cameras with stored frames,
    or no frames pair up."""
    from visemecap.rig.session_file import RawSession

    s = RawSession.open(path)
    try:
        infos = s.cameras
        names = list(cameras) if cameras else list(infos)[:2]
        if len(names) != 2:
            raise InputError(
                f"{path}: stereo calibration needs two cameras, the session has {list(infos)}"
            )
        for n in names:
            if n not in infos:
                raise InputError(
                    f"{path}: no camera {n!r} in the session (cameras: {', '.join(infos)})"
                )
            if not infos[n].store_frames or infos[n].n_images == 0:
                raise InputError(
                    f"{path}: camera {n} has no stored frames; record the calibration capture with "
                    "frames stored (store_frames) so the board can be detected"
                )
        times = [_image_times(s, n, chunk) for n in names]
        fps = min(infos[n].nominal_fps for n in names) or 30.0
        j = np.clip(np.searchsorted(times[1], times[0]), 1, max(len(times[1]) - 1, 1))
        cand = np.stack([j - 1, np.minimum(j, len(times[1]) - 1)], axis=1)
        dt = np.abs(times[1][cand] - times[0][:, None])
        best = cand[np.arange(len(cand)), dt.argmin(axis=1)]
        ok = dt.min(axis=1) <= 0.5e9 / fps
        pairs = np.flatnonzero(ok)
        if pairs.size == 0:
            raise InputError(
                f"{path}: no frames of {names[0]} and {names[1]} were taken within half a frame "
                "period of each other; check the cameras' timestamps"
            )
        step = max(1, math.ceil(pairs.size / max_views))
        pairs = pairs[::step]
        sizes = [(infos[n].width, infos[n].height) for n in names]
    finally:
        s.close()

    def views():
        with RawSession.open(path) as sess:
            for i0 in pairs:
                i1 = int(best[i0])
                a = sess.images(names[0], slice(int(i0), int(i0) + 1))
                b = sess.images(names[1], slice(i1, i1 + 1))
                yield [
                    (a.images[0], f"{Path(path).name}:{names[0]}#{int(a.index[0])}"),
                    (b.images[0], f"{Path(path).name}:{names[1]}#{int(b.index[0])}"),
                ]

    return CaptureInput(
        names,
        sizes,
        int(pairs.size),
        f"session {path!r}, cameras {names}, every {step} pair(s)",
        views,
    )


def _image_times(s, name: str, chunk: int) -> np.ndarray:
    """host_ns of every stored image of a camera, read in chunks (images are large; the
    session reader has no call for the image times alone)."""
    n = s.cameras[name].n_images
    out = []
    for a in range(0, n, chunk):
        out.append(np.asarray(s.images(name, slice(a, min(n, a + chunk))).host_ns, dtype=np.int64))
    return np.concatenate(out) if out else np.zeros(0, np.int64)

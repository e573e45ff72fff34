"""Re-running the marker tracker offline on the lossless video a session kept.

The rig keeps every frame it tracked as lossless video (``[[cameras]] video``, see
``rig/video.py``) with a table mapping each video frame to the camera's frame number and
``host_ns``, and stores the tracking settings (layout, thresholds) of each writer segment. The
live tracker's state carries over from frame to frame, so the files are replayed in the order
they were written, and the tracker starts afresh exactly where the live one did (a new capture
worker: the first file of a run and every reopen of a camera). With the stored settings, the
same pixels and the same frame times, the rows are the live ones, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from visemecap.errors import InputError


@dataclass
class RetrackedCamera:
    """One camera's frames tracked again from its video.

    Attributes
    ----------
    camera : str
    marker_names : list of str
    index : (n,) int64
        The source's frame numbers.
    host_ns : (n,) int64
    segment : (n,) uint16
        Writer segment of each frame.
    markers2d : (n, n_markers, 2) float32
        px, NaN where not seen.
    led : (n,) float32
    files : int
        Video files read.
    notes : list of str
        Files that could not be used whole (missing, half-written), in words.
    """

    camera: str
    marker_names: list[str]
    index: np.ndarray
    host_ns: np.ndarray
    segment: np.ndarray
    markers2d: np.ndarray
    led: np.ndarray
    files: int = 0
    notes: list[str] = field(default_factory=list)


def _stored_config(s, camera: str, segment: int):
    from visemecap.rig.tracking.pipeline import tracking_config_from_json

    rows = s.tracking_configs(camera)
    texts = [t for t, g in zip(rows["config_json"], rows["segment"]) if g == segment]
    if not texts:
        raise InputError(
            f"{s.path}: camera {camera!r} has no tracking settings stored for writer segment "
            f"{segment} (recorded with track = false, or by an older rig); pass --layout DIR "
            "with its <camera>.layout.toml"
        )
    return tracking_config_from_json(texts[-1])


def retrack_camera(s, camera: str, layout=None) -> RetrackedCamera:
    """Track one camera's stored video again.

    Parameters
    ----------
    s : RawSession
    camera : str
    layout : path, optional
        A ``rig layout`` file to track with instead of the stored settings (the rows then
        follow that layout's markers).

    Raises
    ------
    InputError
        The camera kept no video, or has no stored settings and no ``layout`` was given.
    """
    import cv2

    from visemecap.rig.tracking.marker_layout import load_layout
    from visemecap.rig.tracking.pipeline import MarkerPipeline
    from visemecap.rig.video import PART, read_video

    cv2.setNumThreads(1)  # as in the capture worker
    files, frames = s.video_files(camera), s.video_frames(camera)
    if not len(files["path"]):
        raise InputError(
            f"{s.path}: camera {camera!r} kept no video (record with `video = \"ffv1\"` or "
            '"ffvhuff" in its [[cameras]] table to retrack later)'
        )
    override = load_layout(layout).tracking_config() if layout else None
    base = Path(s.path).resolve().parent
    out = {k: [] for k in ("index", "host_ns", "segment", "markers2d", "led")}
    names: list[str] | None = None
    pipeline = None
    res = RetrackedCamera(camera, [], *([None] * 5))
    # in the order the files were written (rows may reach the table a little out of order)
    order = np.lexsort((files["file_number"], files["segment"]))
    for i in order:
        rel = files["path"][i]
        seg, number = int(files["segment"][i]), int(files["file_number"][i])
        cfg = override or _stored_config(s, camera, seg)
        names = list(cfg.marker_names)
        if pipeline is None or files["tracker_restart"][i]:
            pipeline = MarkerPipeline(cfg)
        mine = np.flatnonzero((frames["segment"] == seg) & (frames["file_number"] == number))
        mine = mine[np.argsort(frames["position"][mine], kind="stable")]
        if not len(mine):
            continue  # a file no frame went into (none is left on disk)
        path = base / rel
        if not path.exists():
            if not Path(str(path) + PART).exists():
                res.notes.append(f"{rel}: missing ({len(mine)} frames not retracked)")
                pipeline = None  # the next file's tracker state cannot be repeated
                continue
            path = Path(str(path) + PART)
            res.notes.append(f"{rel}: half-written (the rig stopped while writing it)")
        else:  # a finished file: refused when its bytes do not match their checksum
            s.check_video_file(rel)
        n = 0
        for k, image in zip(mine, read_video(path)):
            r = pipeline.process(image, int(frames["host_ns"][k]))
            out["index"].append(frames["index"][k])
            out["host_ns"].append(frames["host_ns"][k])
            out["segment"].append(seg)
            out["markers2d"].append(r.markers2d)
            out["led"].append(r.led)
            n += 1
        res.files += 1
        if n < len(mine):
            res.notes.append(f"{path.name}: {len(mine) - n} of {len(mine)} frames not readable")
    m = len(names or [])
    res.marker_names = names or []
    res.index = np.array(out["index"], np.int64)
    res.host_ns = np.array(out["host_ns"], np.int64)
    res.segment = np.array(out["segment"], np.uint16)
    res.markers2d = (
        np.stack(out["markers2d"]).astype(np.float32) if out["markers2d"] else np.zeros((0, m, 2))
    )
    res.led = np.array(out["led"], np.float32)
    return res


@dataclass(frozen=True)
class Agreement:
    """How retracked rows compare with the live ones on the frames both have.

    Attributes
    ----------
    frames : int
        Frames in both (matched by writer segment and host_ns).
    identical : int
        Of those, frames whose 2D rows are bit for bit the live ones (NaN where NaN).
    live_only : int
        Live frames with no video frame (left out of the video, or in a missing file).
    """

    frames: int
    identical: int
    live_only: int


def compare_with_live(s, r: RetrackedCamera) -> Agreement:
    """Compare retracked rows with the live 2D rows of the same camera."""
    live = s.frames(r.camera)
    key_live = live.segment.astype(np.int64) << 48 ^ live.host_ns
    key_re = r.segment.astype(np.int64) << 48 ^ r.host_ns
    both, i_live, i_re = np.intersect1d(key_live, key_re, return_indices=True)
    if live.markers2d.shape[1:] != r.markers2d.shape[1:]:
        return Agreement(len(both), 0, len(key_live) - len(both))
    a, b = live.markers2d[i_live], r.markers2d[i_re]
    same = ((a == b) | (np.isnan(a) & np.isnan(b))).all(axis=(1, 2))
    return Agreement(len(both), int(same.sum()), len(key_live) - len(both))


def write_retracked_csv(s, results: list[RetrackedCamera], out) -> int:
    """The retracked rows as ``rig export --what markers2d`` writes the live ones (same
    header, takes, frames and number format); the number of data rows."""
    from visemecap.rig.cli.export import HEADERS, markers2d_csv_rows

    out.write(",".join(HEADERS["markers2d"]) + "\n")
    rows = 0
    for t in s.takes:
        seg = s.take_window(t.take_id)[2]
        for r in results:
            live = s.take_frames(t.take_id, r.camera)
            pick = np.flatnonzero((r.segment == seg) & np.isin(r.host_ns, live.host_ns))
            if not len(pick):
                continue
            text = markers2d_csv_rows(
                t.take_id,
                r.camera,
                r.marker_names,
                r.index[pick],
                r.host_ns[pick],
                r.markers2d[pick],
            )
            rows += text.count("\n")
            out.write(text)
    return rows

"""``rig view``: a take rendered to a video with the tracked markers drawn where they are."""

import cv2
import numpy as np
import pytest

from visemecap.rig.cli import main
from visemecap.rig.session_file import RawSessionWriter, SessionMetadata, TakeStart

W, H, N = 160, 120, 12
MARKERS = ["a", "b"]


def make_session(path, store_frames):
    w = RawSessionWriter.create(
        path, SessionMetadata("s1", "test", 100, "", "t", True), fsync=False
    )
    w.add_camera("left", "sim:speaker", W, H, 300.0, MARKERS, store_frames)
    w.begin_take(TakeStart("t1", "taNat", "aNa", 0, 100, "vcv", ("D", "a", "N", "a", "D"), 1_000))
    host = 1_000 + np.arange(N, dtype=np.int64) * 3_333_333
    xy = np.zeros((N, 2, 2), np.float32)
    xy[:, 0] = [40, 50]
    xy[:, 1, 0] = 100 + np.arange(N)
    xy[:, 1, 1] = 70
    xy[5, 1] = np.nan  # not seen in frame 5
    imgs = np.full((N, H, W), 10, np.uint8) if store_frames else None
    w.append_frames(
        "left",
        np.arange(N),
        host,
        -np.ones(N, np.int64),
        np.zeros(N, np.uint32),
        xy,
        np.zeros(N, np.float32),
        imgs,
    )
    w.end_take("t1", "complete", int(host[-1]) + 1)
    w.close()
    return xy


def read_video(path):
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    return frames


def ring_pixels(img, x, y, r=6):
    """Mean colourfulness on a circle of radius r around (x, y)."""
    ang = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    px = np.round(x + r * np.cos(ang)).astype(int), np.round(y + r * np.sin(ang)).astype(int)
    ring = img[px[1], px[0]].astype(int)
    return (ring.max(axis=1) - ring.min(axis=1)).mean() + ring.mean()


@pytest.mark.parametrize("store_frames", [True, False])
def test_view_draws_each_tracked_marker_where_it_was(tmp_path, store_frames):
    session = tmp_path / "s.h5"
    xy = make_session(session, store_frames)
    out = tmp_path / "take.mkv"
    assert main(["view", str(session), "--take", "t1", "--out", str(out)]) == 0
    frames = read_video(out)
    assert len(frames) == N and frames[0].shape == (H, W, 3)
    for k in (0, 5, 11):
        img = frames[k]
        assert ring_pixels(img, *xy[k, 0]) > 100  # the circle around marker a
        if k != 5:
            assert ring_pixels(img, *xy[k, 1]) > 100
        assert ring_pixels(img, 20, 100) < 40  # and nothing elsewhere
    assert main(["view", str(session), "--take", "t1", "--out", str(out)]) == 3  # no overwrite


def test_view_unknown_take_is_an_input_error(tmp_path, capsys):
    session = tmp_path / "s.h5"
    make_session(session, False)
    assert main(["view", str(session), "--take", "nope", "--out", str(tmp_path / "x.mp4")]) == 3
    assert "no take 'nope'" in capsys.readouterr().err

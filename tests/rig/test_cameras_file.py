"""``file:`` sources: real OpenCV decoding of an FFV1 video written in the test."""

import time

import cv2
import numpy as np
import pytest

from visemecap.errors import InputError
from visemecap.rig.frames import EndOfStream, FrameFlags, open_source
from visemecap.rig.tracking.detect import detect_markers

W, H = 512, 384


def write_video(path, n, fps):
    """n frames, each with one bright square whose position encodes the frame index."""
    rng = np.random.default_rng(0)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (W, H), isColor=False)
    assert writer.isOpened()
    frames = []
    for k in range(n):
        img = rng.integers(0, 30, (H, W), dtype=np.uint8)
        x, y = 20 + 4 * k, 100 + 2 * k
        img[y : y + 3, x : x + 3] = 200
        writer.write(img)
        frames.append(img)
    writer.release()
    return frames


def test_fast_replay_is_lossless_indexed_and_ends(tmp_path):
    path = tmp_path / "take.mkv"
    frames = write_video(path, 40, 300.0)
    src = open_source(f"file:{path}?pace=fast", "left")
    assert (src.width, src.height, src.nominal_fps) == (W, H, 300.0)
    src.open()
    got = []
    with pytest.raises(EndOfStream):
        while True:
            got.append(src.read())
    src.close()
    assert [r.index for r in got] == list(range(40))
    for rec, img in zip(got, frames):
        assert np.array_equal(rec.image, img)  # FFV1 round-trips exactly
        assert rec.flags & FrameFlags.TIMESTAMP_ESTIMATED and rec.sequence is None
    dt = np.diff([r.host_ns for r in got])
    np.testing.assert_allclose(dt, 1e9 / 300, atol=1)
    # and markers detected in a replayed frame are where they were drawn
    det = detect_markers(got[10].image)
    np.testing.assert_allclose(det.xy, [[20 + 40 + 1, 100 + 20 + 1]], atol=0.01)


def test_realtime_replay_is_paced_at_the_video_rate(tmp_path):
    path = tmp_path / "slow.mkv"
    write_video(path, 21, 100.0)
    src = open_source(f"file:{path}", "left")
    src.open()
    t0 = time.monotonic()
    recs, delivered = [], []
    for _ in range(21):
        recs.append(src.read())
        delivered.append(time.monotonic_ns())
    elapsed = time.monotonic() - t0
    src.close()
    assert elapsed >= 0.19  # 20 periods of 10 ms
    # never delivered before its time in the video
    assert all(d >= r.host_ns for d, r in zip(delivered, recs))
    np.testing.assert_allclose(np.diff([r.host_ns for r in recs]), 10e6, atol=1)


def test_fps_override_and_bad_files(tmp_path):
    path = tmp_path / "take.mkv"
    write_video(path, 3, 30.0)
    assert open_source(f"file:{path}?fps=300", "c").nominal_fps == 300.0
    with pytest.raises(InputError, match="does not exist"):
        open_source(f"file:{tmp_path}/missing.mkv", "c")
    junk = tmp_path / "junk.mkv"
    junk.write_bytes(b"not a video at all" * 100)
    with pytest.raises(InputError, match="not a video"):
        open_source(f"file:{junk}", "c")
    with pytest.raises(InputError, match="pace"):
        open_source(f"file:{path}?pace=slow", "c")
    with pytest.raises(InputError, match="unknown file: parameter"):
        open_source(f"file:{path}?speed=2", "c")


def test_a_recorded_virtual_camera_video_replays_and_tracks_against_its_truth(tmp_path):
    from visemecap.rig.tracking.pipeline import MarkerPipeline, layout_tracking_config
    from visemecap.simulators.virtual_camera import SpeakerScene, VirtualCamera, default_sim_rig

    scene = SpeakerScene(seed=2)
    cam = VirtualCamera(default_sim_rig()[1], scene, seed=2)
    path = tmp_path / "right.mkv"
    writer = cv2.VideoWriter(
        str(path), cv2.VideoWriter_fourcc(*"FFV1"), 300.0, (W, H), isColor=False
    )
    truth = []
    for k in range(60):
        img, tr = cam.render(k)
        writer.write(img)
        truth.append(tr.xy)
    writer.release()
    cfg = layout_tracking_config(cam.camera, scene.layout_world, scene.marker_names, cam.led_roi)
    pipe = MarkerPipeline(cfg)
    src = open_source(f"file:{path}?pace=fast", "right")
    src.open()
    err = []
    for k in range(60):
        rec = src.read()
        assert rec.index == k
        res = pipe.process(rec.image, rec.host_ns)
        err.append(np.linalg.norm(res.markers2d - truth[k], axis=1))
    src.close()
    err = np.array(err)
    assert np.isfinite(err).all()
    assert np.sqrt(np.mean(err**2)) < 0.1

"""Lossless video off the capture path (rig.video): exact round trip, a full encoder ring
drops without waiting, a killed encoder leaves finished files whole and the one being written
recognisable, and the session tables that map video frames to the beat clock."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from visemecap.errors import InputError
from visemecap.rig.frames import open_source
from visemecap.rig.session_file import RawSession, RawSessionWriter, SessionMetadata
from visemecap.rig.tracking.pipeline import tracking_config_from_json, tracking_config_to_json
from visemecap.rig.video import CODECS, PART, VideoRecorder, encoder_speed, read_video

W, H = 64, 48


def noisy_frames(n: int, seed: int = 0) -> np.ndarray:
    """Frames a lossless coder cannot shortcut: dark noise with a moving bright dot."""
    rng = np.random.default_rng(seed)
    f = (20 + rng.normal(0, 6, (n, H, W))).clip(0, 255).astype(np.uint8)
    for k in range(n):
        f[k, 10:14, 5 + k % 50 : 9 + k % 50] = 240
    return f


def wait_closed(rec: VideoRecorder, count: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while sum(m[0] == "closed" for m in rec.messages) < count:
        assert time.monotonic() < deadline, f"encoder closed no file: {rec.messages}"
        rec.poll()
        time.sleep(0.02)


@pytest.mark.parametrize("codec", sorted(CODECS))
def test_round_trip_is_exact_and_files_are_cut_where_asked(tmp_path, codec):
    frames = noisy_frames(40)
    rec = VideoRecorder("cam", codec, W, H, 300.0, n_slots=64, fsync=True)
    rec.start()
    suffix = CODECS[codec].suffix
    rec.open_file(tmp_path / f"a{suffix}")
    accepted = [rec.offer(f) for f in frames[:15]]
    rec.open_file(tmp_path / f"b{suffix}")  # closes a
    accepted += [rec.offer(f) for f in frames[15:]]
    rec.stop()
    assert all(accepted), "64 slots hold 40 frames: none may be left out"
    closed = [m for m in rec.messages if m[0] == "closed"]
    assert [(os.path.basename(m[1]), m[2]) for m in closed] == [
        (f"a{suffix}", 15),
        (f"b{suffix}", 25),
    ]
    assert not list(tmp_path.glob(f"*{PART}")), "finished files are renamed into place"
    a = np.stack(list(read_video(tmp_path / f"a{suffix}")))
    b = np.stack(list(read_video(tmp_path / f"b{suffix}")))
    np.testing.assert_array_equal(np.concatenate([a, b]), frames)


def test_a_full_ring_leaves_frames_out_without_waiting(tmp_path):
    frames = noisy_frames(12)
    rec = VideoRecorder("cam", "ffvhuff", W, H, 300.0, n_slots=3, fsync=False)
    rec.start()
    rec.open_file(tmp_path / "a.nut")
    os.kill(rec._proc.pid, signal.SIGSTOP)  # the encoder takes nothing from now on
    try:
        accepted = [rec.offer(f) for f in frames]  # would hang here if offer waited
    finally:
        os.kill(rec._proc.pid, signal.SIGCONT)
    rec.stop()
    assert accepted == [True] * 3 + [False] * 9
    np.testing.assert_array_equal(np.stack(list(read_video(tmp_path / "a.nut"))), frames[:3])


@pytest.mark.parametrize("codec", sorted(CODECS))
def test_killed_encoder_leaves_finished_files_whole(tmp_path, codec):
    frames = noisy_frames(60, seed=3)
    suffix = CODECS[codec].suffix
    rec = VideoRecorder("cam", codec, W, H, 300.0, n_slots=64, fsync=True)
    rec.start()
    rec.open_file(tmp_path / f"a{suffix}")
    for f in frames[:20]:
        assert rec.offer(f)
    rec.close_file()
    wait_closed(rec, 1)
    rec.open_file(tmp_path / f"b{suffix}")
    for f in frames[20:]:
        assert rec.offer(f)
    time.sleep(0.5)
    os.kill(rec._proc.pid, signal.SIGKILL)
    rec.stop()
    np.testing.assert_array_equal(np.stack(list(read_video(tmp_path / f"a{suffix}"))), frames[:20])
    assert not (tmp_path / f"b{suffix}").exists()
    part = tmp_path / f"b{suffix}{PART}"
    assert part.exists(), "the file being written is left as .part"
    got = list(read_video(part))  # whatever reached the disk, in order, exact
    assert len(got) <= 40
    for k, img in enumerate(got):
        np.testing.assert_array_equal(img, frames[20 + k])


def test_unreadable_file_is_an_input_error(tmp_path):
    bad = tmp_path / "x.mkv"
    bad.write_bytes(b"not a video at all" * 10)
    with pytest.raises(InputError, match="x.mkv"):
        list(read_video(bad))


def test_encoder_speed_is_measured():
    s = encoder_speed("ffvhuff", W, H, 300.0, n_frames=20)
    assert s.frames == 20 and s.ms_per_frame > 0


def test_tracking_config_round_trips_bit_for_bit():
    cfg = open_source("sim:speaker?camera=left", "left").tracking_config()
    back = tracking_config_from_json(tracking_config_to_json(cfg))
    np.testing.assert_array_equal(back.template_xy, cfg.template_xy)
    assert back.template_xy.dtype == cfg.template_xy.dtype
    for k in cfg.__dict__:
        if k != "template_xy":
            assert getattr(back, k) == getattr(cfg, k), k
    with pytest.raises(InputError):
        tracking_config_from_json('{"template_xy": 3}')


def test_session_tables_map_video_frames_and_survive_a_resume(tmp_path):
    path = tmp_path / "s.h5"
    meta = SessionMetadata("s", "spk", 100, "", "test", True)
    with RawSessionWriter.create(path, meta) as w:
        w.add_camera("left", "sim:x", W, H, 300.0, ["m1"], False)
        w.add_camera("plain", "sim:y", W, H, 300.0, ["m1"], False)
        w.add_tracking_config("left", '{"a": 1}')
        w.add_video_file("left", "s.h5.video/left/s000-00000.mkv", 0, "ffv1", True, 5)
        w.append_video_frames("left", [0, 0], [0, 1], [10, 11], [100, 200])
    with RawSessionWriter.resume(path) as w:
        w.add_camera("left", "sim:x", W, H, 300.0, ["m1"], False)
        w.add_video_file("left", "s.h5.video/left/s001-00000.mkv", 0, "ffv1", True, 7)
        w.append_video_frames("left", [0], [0], [3], [50])
    with RawSession.open(path) as s:
        vf, vr = s.video_files("left"), s.video_frames("left")
        assert vf["path"] == ["s.h5.video/left/s000-00000.mkv", "s.h5.video/left/s001-00000.mkv"]
        assert vf["segment"].tolist() == [0, 1] and vf["tracker_restart"].tolist() == [1, 1]
        assert vr["index"].tolist() == [10, 11, 3] and vr["host_ns"].tolist() == [100, 200, 50]
        assert vr["position"].tolist() == [0, 1, 0] and vr["segment"].tolist() == [0, 0, 1]
        assert s.tracking_configs("left")["config_json"] == ['{"a": 1}']
        assert s.video_files("plain")["path"] == [] and len(s.video_frames("plain")["index"]) == 0


def test_rig_check_reports_encoder_margin_and_fails_when_it_cannot_keep_up():
    from visemecap.rig.cli.check import _check_video
    from visemecap.rig.config import CameraConfig

    ok = _check_video(
        [CameraConfig(name="a", uri="sim:speaker?camera=left&fps=30", video="ffvhuff")], 10
    )
    assert "ms/frame CPU" in ok[0] and "margin" in ok[-1]
    assert not any("FAILED" in line for line in ok)
    # FFV1 of 512 x 384 frames at 2000 fps needs ~7 cores here: beyond one on any machine
    fast = "sim:speaker?camera=left&fps=2000&exposure_ms=0.2"
    bad = _check_video([CameraConfig(name="b", uri=fast, video="ffv1")], 10)
    assert "FAILED" in bad[0] and "cannot keep up" in bad[0]
    assert "FAILED" in bad[-1] and "ffvhuff" in bad[-1]

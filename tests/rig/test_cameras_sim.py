"""``sim:`` sources and the capture worker: faults reach the consumer as events it can act on."""

import numpy as np
import pytest

from visemecap.errors import DeviceError, InputError
from visemecap.rig.frames import FrameFlags, FrameRecord, open_source
from visemecap.rig.ring import CapturedFrame, CaptureWorker


def drain(worker, limit=5000, release=True):
    frames, events = [], []
    while len(frames) + len(events) < limit:
        item = worker.get(timeout_s=30.0)  # generous: the machine may be busy
        if item is None:
            break
        if isinstance(item, CapturedFrame):
            frames.append(
                (
                    item.record.index,
                    item.record.host_ns,
                    item.record.flags,
                    None if item.markers2d is None else item.markers2d.copy(),
                )
            )
            if release:
                worker.release()
        else:
            events.append(item)
            if item.kind in ("disconnect", "end"):
                break
    return frames, events


def test_sim_source_gives_frame_records_and_flags_injected_drops():
    src = open_source("sim:speaker?camera=left&pace=fast&drop=5,6", "left")
    src.open()
    recs = [src.read() for _ in range(10)]
    src.close()
    assert all(isinstance(r, FrameRecord) and r.image.shape == (384, 512) for r in recs)
    assert [r.index for r in recs] == [0, 1, 2, 3, 4, 7, 8, 9, 10, 11]
    assert [r.sequence for r in recs] == [r.index for r in recs]
    gaps = [bool(r.flags & FrameFlags.GAP_BEFORE) for r in recs]
    assert gaps == [False] * 5 + [True] + [False] * 4
    assert all(r.flags & FrameFlags.SYNTHETIC for r in recs)


def test_sim_disconnect_raises_device_error():
    src = open_source("sim:speaker?camera=right&pace=fast&disconnect_at=0.05", "right")
    src.open()
    with pytest.raises(DeviceError, match="disconnected"):
        for _ in range(100):
            src.read()


def test_bad_sim_uris_are_input_errors():
    with pytest.raises(InputError, match="no camera 'middle'"):
        open_source("sim:speaker?camera=middle", "c")
    with pytest.raises(InputError, match="unknown sim scene"):
        open_source("sim:office", "left")
    with pytest.raises(InputError, match="occlude"):
        open_source("sim:speaker?camera=left&occlude=3@x", "left")


def test_worker_reports_stall_then_disconnect_and_tracking_survives_the_gap(tmp_path):
    uri = "sim:speaker?camera=left&pace=fast&stall_at=0.3&stall_s=0.4&disconnect_at=1.2"
    cfg = open_source(uri, "left").tracking_config()
    truth_path = tmp_path / "truth.npz"
    w = CaptureWorker(
        uri,
        "left",
        tracking=cfg,
        read_timeout_s=0.2,
        n_slots=16,
        options={"truth_path": str(truth_path)},
    )
    w.start()
    try:
        frames, events = drain(w)
    finally:
        w.stop()
    kinds = [e.kind for e in events]
    assert kinds == ["stall", "disconnect"], kinds
    assert "disconnected at 1.200 s" in events[-1].message
    idx = np.array([f[0] for f in frames])
    gap = np.nonzero(np.diff(idx) > 1)[0]
    assert len(gap) == 1 and idx[gap[0] + 1] - idx[gap[0]] - 1 == pytest.approx(0.4 * 300, abs=2)
    assert frames[gap[0] + 1][2] & FrameFlags.GAP_BEFORE
    assert frames[gap[0] + 1][2] & FrameFlags.STALL_BEFORE
    assert not any(f[2] & FrameFlags.STALL_BEFORE for f in frames[: gap[0] + 1])
    # tracked in the worker, checked against the virtual camera's own truth
    truth = np.load(truth_path)
    assert truth["index"].tolist() == idx.tolist()
    mk = np.array([f[3] for f in frames])
    err = np.linalg.norm(mk - truth["xy"], axis=2)
    assert np.isfinite(mk[: gap[0] + 1]).all()
    assert np.nanmax(err) < 0.5  # NaN while relabelling after the gap, never a swap
    assert np.isfinite(mk[-20:]).all()  # labelled again once the face is near neutral


def test_a_full_ring_drops_live_frames_and_says_so_once():
    # a live (real-time) camera: while the ring is full its frames are dropped
    # (buffers=0: the virtual driver never loses frames itself, however slow the machine)
    w = CaptureWorker("sim:speaker?camera=left&buffers=0&disconnect_at=0.25", "left", n_slots=4)
    w.start()
    try:
        frames, events = drain(w, release=False)
    finally:
        w.stop()
    assert len(frames) == 4  # never released: the ring holds exactly its slots
    drops = [e for e in events if e.kind == "drop"]
    assert len(drops) == 1 and drops[0].reason == "ring-full"
    assert drops[0].index == frames[-1][0]  # dropped after the last frame in the ring
    assert drops[0].count == pytest.approx(0.25 * 300 - 4, abs=1.5)
    assert events[-1].kind == "disconnect"


def test_a_fast_replay_waits_for_the_consumer_instead_of_dropping():
    w = CaptureWorker("sim:speaker?camera=left&pace=fast&disconnect_at=0.3", "left", n_slots=4)
    w.start()
    try:
        frames, events = drain(w)
    finally:
        w.stop()
    assert [f[0] for f in frames] == list(range(len(frames))) and len(frames) >= 85
    assert [e.kind for e in events] == ["disconnect"]


def test_worker_start_fails_clearly_for_a_missing_camera():
    w = CaptureWorker("v4l2:/dev/video99", "left")
    with pytest.raises(DeviceError, match="/dev/video99 does not exist"):
        w.start()


def test_file_source_end_reaches_the_consumer(tmp_path):
    import cv2

    path = tmp_path / "t.mkv"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 300.0, (64, 48), isColor=False)
    for k in range(12):
        vw.write(np.full((48, 64), k, np.uint8))
    vw.release()
    w = CaptureWorker(f"file:{path}?pace=fast", "left")
    w.start()
    try:
        frames, events = drain(w)
    finally:
        w.stop()
    assert [f[0] for f in frames] == list(range(12))
    assert [e.kind for e in events] == ["end"]

"""A slow disk never blocks capture: frames that do not fit are recorded as dropped."""

import threading
import time

import numpy as np
from msgspec.structs import replace

from visemecap.rig.config import CameraConfig, load_rig_config
from visemecap.rig.daemon import CameraThread, Daemon, RecordOptions, WriterThread
from visemecap.rig.frames import FrameRecord
from visemecap.rig.ring import CapturedFrame

N_FRAMES = 2000


class SlowWriter:
    """Stands in for the session writer on a disk that takes 50 ms per frame batch."""

    def __init__(self):
        self.frames = self.dropped = 0
        self.reasons = set()

    def append_frames(self, camera, index, *rest):
        time.sleep(0.05)
        self.frames += len(index)

    def add_drop(self, camera, after_index, host_ns, count, reason):
        self.dropped += count
        self.reasons.add(reason)

    def flush_if_due(self):
        pass

    def close(self):
        pass


class FastWorker:
    """A capture worker that always has the next frame ready (a 300 fps camera and more)."""

    def __init__(self):
        self.sent = 0
        self.done = threading.Event()
        self.image = np.zeros((4, 4), np.uint8)

    def get(self, timeout_s=0.5):
        if self.sent >= N_FRAMES:
            self.done.set()
            time.sleep(0.01)
            return None
        self.sent += 1
        rec = FrameRecord("cam", self.sent, time.monotonic_ns(), self.sent, 0, self.image)
        return CapturedFrame(rec, None, float("nan"), rec.host_ns)

    def release(self, n=1):
        pass

    def stop(self):
        pass


def test_slow_writer_never_blocks_capture_and_every_lost_frame_is_recorded(tmp_path):
    cfg = load_rig_config("sim")
    cfg = replace(cfg, cameras=(), recording=replace(cfg.recording, queue_items=8, frame_batch=10))
    d = Daemon(cfg, RecordOptions(out=tmp_path / "s.h5"))
    writer = SlowWriter()
    d.writer_thread = WriterThread(writer, d.q)
    d.writer_thread.start()
    cam = CameraThread(d, CameraConfig("cam", "sim:speaker", track=False))
    cam.worker = FastWorker()
    t0 = time.monotonic()
    cam.start()
    assert cam.worker.done.wait(10)
    capture_s = time.monotonic() - t0
    d.stopping.set()
    cam.join(5)
    d.q.put(None)
    d.writer_thread.join(30)
    # writing everything would take 200 batches x 50 ms = 10 s; capture was not held up by it
    assert capture_s < 3.0
    assert writer.dropped > 0 and writer.reasons == {"writer-queue-full"}
    assert writer.frames + writer.dropped == N_FRAMES
    assert cam.status.drops == writer.dropped


class DyingWorker(FastWorker):
    """Delivers ``n`` frames, then reports a disconnect (the camera was unplugged)."""

    def __init__(self, n):
        super().__init__()
        self.n = n

    def get(self, timeout_s=0.5):
        from visemecap.rig.ring import CaptureEvent

        if self.sent >= self.n:
            self.done.set()
            return CaptureEvent("disconnect", "cam", time.monotonic_ns(), "USB cable pulled")
        return super().get(timeout_s)


def test_a_lost_camera_is_reported_and_reopened(tmp_path):
    cfg = load_rig_config("sim")
    cfg = replace(cfg, cameras=(), recording=replace(cfg.recording, device_retry_s=0.1))
    d = Daemon(cfg, RecordOptions(out=tmp_path / "s.h5"))
    writer = SlowWriter()
    writer.add_event = lambda *a: writer.__dict__.setdefault("events", []).append(a)
    d.writer_thread = WriterThread(writer, d.q)
    d.writer_thread.start()
    cam = CameraThread(d, CameraConfig("cam", "sim:speaker", track=False))
    first, second = DyingWorker(50), FastWorker()
    cam.worker = first
    opened = []

    def reopen():
        opened.append(time.monotonic())
        cam.worker = second

    cam.open_worker = reopen
    cam.start()
    assert first.done.wait(5) and second.done.wait(10)
    d.stopping.set()
    cam.join(5)
    d.q.put(None)
    d.writer_thread.join(30)
    kinds = [e[1] for e in writer.events]
    assert kinds[:2] == ["camera-lost", "camera-ready"] and len(opened) == 1
    assert "USB cable pulled" in writer.events[0][2]
    assert writer.frames + writer.dropped == 50 + N_FRAMES

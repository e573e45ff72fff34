"""`rig record` with cameras on the metronome's frame trigger (genlock).

The metronome is the independent protocol model (its clock is an exact line in host time,
so every pulse's true host instant is known); the rig runs as its own process with two sim:
cameras on ``trigger = "external"``. Every frame recorded in a take must carry its pulse's
time on the beat clock: within the clock bound that take stored of the true pulse (plus half
the exposure), one pulse per frame, in order.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np

from tests.rig_process import rig_record
from visemecap.rig.frames import FrameFlags
from visemecap.rig.metronome.frame_trigger import FrameTrain
from visemecap.rig.session_file import RawSession
from visemecap.simulators.protocol_metronome import ProtocolMetronome

FPS, EXPOSURE_MS = 100, 3.0

CONFIG = """
[rig]
name = "genlock"
simulated = true
[metronome]
port = "{port}"
sync_interval_s = 0.1
lock_timeout_s = 60
lock_bound_ms = 0.5
[[cameras]]
name = "left"
uri = "sim:speaker?camera=left&fps={fps_left}&exposure_ms={exposure}&prerender=4&seed=1"
track = false
trigger = "external"
[[cameras]]
name = "right"
uri = "sim:speaker?camera=right&fps={fps}&exposure_ms={exposure}&prerender=4&seed=2"
track = false
trigger = "{trigger_right}"
[takes]
count_in_beats = 1
vcv_beats = 2
[recording]
min_free_mb = 1
"""


def run_rig(
    tmp_path: Path, port: str, fps_left: int = FPS, trigger_right: str = "external", env=None
):
    cfg = tmp_path / "rig.toml"
    cfg.write_text(
        CONFIG.format(
            port=port, fps=FPS, fps_left=fps_left, exposure=EXPOSURE_MS, trigger_right=trigger_right
        )
    )
    out = tmp_path / "s.h5"
    args = ["--speed", "200", "--speaker", "t", "--plan", "vcv", "--items", "2", "--reps", "1"]
    r = subprocess.run(
        rig_record(cfg, out, *args, "--no-prompt"),
        env={**os.environ, **(env or {})},
        capture_output=True,
        text=True,
        timeout=300,
    )
    return r, out


def test_triggered_frames_carry_their_pulse_times_on_the_beat_clock(tmp_path):
    with ProtocolMetronome("pty", ppm=3000, seed=5, garbage_per_s=0, corrupt_rate=0) as dev:
        r, out = run_rig(tmp_path, dev.port, env=dev.clock_env())
        assert r.returncode == 0, r.stderr[-3000:]
        (fps, anchor_us), *_ = dev.frame_trains
        train = FrameTrain(fps, anchor_us)
        with RawSession.open(out) as s:
            ev = s.events()
            messages = dict(zip(ev.kind, ev.message, strict=True))
            assert "FRAMES" in messages["metronome-connected"].split("extensions=")[1].split()
            assert messages["frame-trigger"] == f"fps={FPS} anchor_us={anchor_us}"
            takes = [t for t in s.takes if t.status == "complete"]
            assert len(takes) == 2
            n = 0
            for t in takes:
                for cam in ("left", "right"):
                    f = s.take_frames(t.take_id, cam)
                    # 2 beats at 200 spm = 60 pulses; a loaded host may drop frames (the
                    # sim camera's buffers overrun), which the pulse check below allows for
                    assert len(f.index) >= 10
                    assert np.all(f.flags & FrameFlags.TRIGGERED)
                    pulse_ns = f.host_ns - EXPOSURE_MS * 1e6 / 2  # stored: mid-exposure
                    # the pulse each frame is on, by the device's truth
                    dev_us = np.array([dev.unwrapped_at(int(h)) for h in pulse_ns])
                    k = train.nearest(dev_us)
                    true_ns = np.array([dev.host_ns_of(int(p)) for p in train.pulse_us(k)])
                    err = np.abs(pulse_ns - true_ns)
                    assert np.all(err <= t.clock_bound_ns + 1_000), (err.max(), t.clock_bound_ns)
                    # one pulse per frame, in order: consecutive frames on consecutive pulses
                    assert np.array_equal(np.diff(k), np.diff(f.index))
                    n += len(k)
    assert n > 100


def test_cameras_on_one_trigger_must_agree_on_their_rate(tmp_path):
    r, _ = run_rig(tmp_path, "sim", fps_left=120)
    assert r.returncode == 3, r.stderr[-2000:]
    assert "cameras.trigger" in r.stderr and "Traceback" not in r.stderr


def test_a_metronome_without_the_frame_trigger_is_refused_by_name(tmp_path):
    with ProtocolMetronome("pty", garbage_per_s=0, corrupt_rate=0, frames=False) as dev:
        r, out = run_rig(tmp_path, dev.port)
    assert r.returncode == 1, r.stderr[-2000:]
    assert "no frame trigger" in r.stderr and 'trigger = "free"' in r.stderr
    assert "Traceback" not in r.stderr

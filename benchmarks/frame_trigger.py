"""The frame trigger (genlock): pulse jitter on the firmware's clock, frame times on the beat clock.

1. ``simavr``: the firmware on a simulated ATmega328P (paced at ``--speed`` times real time),
   told ``FRAMES --fps`` and ``TEMPO --tempo``, runs ``--seconds`` of device time across the
   32-bit counter wrap. Every rising edge of its TRIGGER pin, timed by the CPU cycle of the
   compare match, against the schedule the device announced (``t_a + round(k * 1e6 / fps)``
   µs, plus the compare unit's half tick): the jitter (max and RMS), pulses missing or extra,
   the spacing against the exact period ``1e6 / fps`` (which adds the schedule's rounding to
   whole µs), and how many beats fell on a pulse. Goal: jitter <= 2 µs.
2. ``cameras``: ``rig record`` (its own process) with two ``sim:`` cameras on
   ``trigger = "external"`` at ``--camera-fps``, against the independent protocol model (its
   clock an exact line in host time, +``--ppm``, 0.1-5 ms latency). Each recorded frame's time
   minus half its exposure against its pulse's true host instant: max and median over every
   frame of every take, with the largest clock bound a take stored.

Run ``python benchmarks/frame_trigger.py`` (``--skip-cameras`` for the first part only). The
load average is printed on each line; the first part needs the AVR toolchain and simavr.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from visemecap.rig.frames import FrameFlags
from visemecap.rig.metronome.frame_trigger import FrameTrain
from visemecap.rig.metronome.link import MetronomeLink

MOD = 1 << 32


def load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def simavr_part(a) -> float:
    from visemecap.simulators.simavr_metronome import (
        pulse_errors,
        simavr_metronome,
        toolchain_missing,
    )

    reason = toolchain_missing()
    if reason:
        print(f"frame_trigger simavr: skipped ({reason})")
        return float("nan")
    beats: list = []
    start_us = MOD - int(a.seconds * 1e6 / 2)  # the counter wraps half-way through
    with tempfile.TemporaryDirectory(prefix="frame-trigger-") as work:
        with simavr_metronome(start_us, speed=a.speed, workdir=work) as sim:
            link = MetronomeLink(sim.pty_path, on_beat=beats.append, sync_interval_s=0)
            try:
                link.open()
                train = link.set_frames(a.fps)
                link.set_tempo(a.tempo)
                link.start()
                deadline = time.monotonic() + a.seconds / a.speed
                while time.monotonic() < deadline:
                    time.sleep(0.05)
                link.set_frames(0)
                stopped = link.frames_changed_us
                link.stop()
            finally:
                link.close()
    rise, fall = sim.trigger_edges()
    sel = (rise >= train.anchor_us - 1) & (rise < stopped)
    k, err = pulse_errors(rise[sel], train)
    missing = int(k[-1] - k[0] + 1 - len(k))
    extra = int(len(k) - len(np.unique(k)))
    spacing = np.diff(rise[sel]) - 1e6 / a.fps
    beat_us = np.array([b.device_us_unwrapped for b in beats], dtype=np.int64)
    on_pulse = int(np.sum(train.pulse_us(train.nearest(beat_us)) == beat_us))
    width = fall[sel] - rise[sel]
    wrapped = bool(rise[sel].min() < MOD < rise[sel].max())
    jitter = float(np.max(np.abs(err)))
    print(
        f"frame_trigger simavr {a.fps} Hz at {a.tempo} spm: jitter against the schedule max "
        f"{jitter:.4f} us, rms {np.sqrt(np.mean(err**2)):.4f} us over {len(k)} pulses "
        f"(missing {missing}, extra {extra}); spacing against 1e6/fps within "
        f"{np.max(np.abs(spacing)):.3f} us; width {np.median(width):.1f} us; beats on a pulse "
        f"{on_pulse}/{len(beat_us)}; counter wrapped: {'yes' if wrapped else 'no'}; "
        f"speed {a.speed:g}x; load {load()}"
    )
    print(f"frame_trigger goal jitter <= 2 us: {'PASS' if jitter <= 2 and not missing else 'FAIL'}")
    return jitter


CONFIG = """
[rig]
name = "frame-trigger-bench"
simulated = true
[metronome]
port = "{port}"
sync_interval_s = 0.1
lock_timeout_s = {lock_timeout}
lock_bound_ms = 0.5
[[cameras]]
name = "left"
uri = "sim:speaker?camera=left&fps={fps}&exposure_ms={exposure}&prerender=4&seed=1"
track = false
trigger = "external"
[[cameras]]
name = "right"
uri = "sim:speaker?camera=right&fps={fps}&exposure_ms={exposure}&prerender=4&seed=2"
track = false
trigger = "external"
[takes]
count_in_beats = 1
vcv_beats = 4
[recording]
min_free_mb = 1
"""


def cameras_part(a) -> None:
    from visemecap.rig.session_file import RawSession
    from visemecap.simulators.protocol_metronome import ProtocolMetronome

    rig = [sys.executable, "-c", "import sys; from visemecap.rig.cli import main; sys.exit(main())"]
    with tempfile.TemporaryDirectory(prefix="frame-trigger-") as work:
        cfg, out = Path(work) / "rig.toml", Path(work) / "s.h5"
        with ProtocolMetronome("uart", ppm=a.ppm, seed=3, garbage_per_s=0.2) as dev:
            cfg.write_text(
                CONFIG.format(
                    port=dev.port,
                    fps=a.camera_fps,
                    exposure=a.exposure_ms,
                    lock_timeout=a.lock_timeout,
                )
            )
            cmd = [*rig, "record", "--config", str(cfg), "--out", str(out), "--speed"]
            cmd += [str(a.tempo), "--plan", "vcv", "--items", str(a.items), "--reps", "1"]
            r = subprocess.run(
                [*cmd, "--no-prompt", "--speaker", "bench"],
                env={**os.environ, **dev.usb_ids_env(), **dev.clock_env()},
                capture_output=True,
                text=True,
            )
            if r.returncode != 0:
                print(
                    f"frame_trigger cameras: rig record failed ({r.returncode}): {r.stderr[-500:]}"
                )
                return
            fps, anchor_us = dev.frame_trains[0]
            train = FrameTrain(fps, anchor_us)
            errs, bounds, n_untriggered = [], [], 0
            with RawSession.open(out) as s:
                for t in (t for t in s.takes if t.status == "complete"):
                    bounds.append(t.clock_bound_ns)
                    for cam in ("left", "right"):
                        f = s.take_frames(t.take_id, cam)
                        n_untriggered += int(np.sum(~(f.flags & FrameFlags.TRIGGERED).astype(bool)))
                        pulse_ns = f.host_ns - a.exposure_ms * 1e6 / 2
                        dev_us = np.array([dev.unwrapped_at(int(h)) for h in pulse_ns])
                        true = [
                            dev.host_ns_of(int(p)) for p in train.pulse_us(train.nearest(dev_us))
                        ]
                        errs.append(np.abs(pulse_ns - np.array(true, dtype=np.float64)) / 1e6)
    err = np.concatenate(errs) if errs else np.zeros(0)
    if not len(err):
        print("frame_trigger cameras: no frame recorded in a complete take")
        return
    print(
        f"frame_trigger cameras 2 x sim {a.camera_fps} fps on the trigger, UART model "
        f"{a.ppm:+.0f} ppm: max |frame time - exposure/2 - true pulse| = {err.max():.3f} ms, "
        f"median {np.median(err):.3f} ms over {len(err)} frames of {len(bounds)} takes "
        f"(frames not on a pulse {n_untriggered}); largest take clock bound "
        f"{max(bounds) / 1e6:.3f} ms; load {load()}"
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--fps", type=int, default=300, help="trigger rate in simavr, Hz")
    p.add_argument("--tempo", type=int, default=200, help="beats per minute")
    p.add_argument("--seconds", type=float, default=20.0, help="device time in simavr, s")
    p.add_argument("--speed", type=float, default=4.0, help="simavr pacing, x real time")
    p.add_argument("--camera-fps", type=int, default=100, help="sim cameras' rate, Hz")
    p.add_argument("--exposure-ms", type=float, default=3.0)
    p.add_argument("--ppm", type=float, default=3000.0, help="protocol model's clock error")
    p.add_argument("--items", type=int, default=3, help="takes recorded with the cameras")
    p.add_argument("--lock-timeout", type=float, default=90.0)
    p.add_argument("--skip-cameras", action="store_true")
    a = p.parse_args(argv)
    simavr_part(a)
    if not a.skip_cameras:
        cameras_part(a)
    return 0


if __name__ == "__main__":
    sys.exit(main())

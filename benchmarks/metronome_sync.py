"""Beats mapped to host time against the truth, per metronome device model.

Each device model runs as its own process behind a real pty, with its clock off by ``--ppm``
(+150 and +3000 by default), 0.1-5 ms first-in first-out line latency each way and a
32-bit counter that wraps during the recorded beats:

``uart``    the independent protocol model (``simulators/protocol_metronome.py``) behind a
            115,200-baud UART and a USB bridge (FTDI ids);
``usb``     the same on native USB (1 ms frames, Leonardo ids);
``pty``     the same on a bare pty (no wire, no USB ids);
``simavr``  the real firmware in simavr (a 117,647-baud UART, as on an Uno), behind a relay
            adding the bridge's latency, announced with the Uno's USB ids.

The rig's :class:`MetronomeLink` opens it with ``transport = "auto"`` and waits for the
clock lock as a session does (bound over a take of 11 beats at ``--tempo`` within
``--lock-bound-ms``), then records ``--seconds`` of beats, mapping each online with the fit
current when it arrived. Printed per model: max and median |mapped - true| over every beat,
the largest per-beat bound, the lock time; then the goal (max <= 0.5 ms) and the moonshot
(max <= 0.2 ms) over all models. Under heavy machine load the host's scheduling widens every
round trip; the load average is printed on each line.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from visemecap.rig.metronome.clock import ClockMap
from visemecap.rig.metronome.link import MetronomeLink
from visemecap.rig.metronome.protocol import COUNTER_MOD

MODELS = ("uart", "usb", "pty", "simavr")
TAKE_BEATS = 11  # the longest take of the default plan: 3 count-in + 8 word beats


@contextlib.contextmanager
def protocol_model(kind: str, ppm: float, start_us: int, seed: int):
    """The protocol model in a child process; yields (port, env, truth()) where truth()
    (after the process ended) maps raw device µs -> true host ns."""
    work = Path(tempfile.mkdtemp(prefix="metronome-sync-"))
    truth_csv = work / "truth.csv"
    cmd = [
        sys.executable,
        "-m",
        "visemecap.simulators.protocol_metronome",
        "--transport",
        kind,
        "--ppm",
        repr(ppm),
        "--start-us",
        str(start_us),
        "--seed",
        str(seed),
        "--truth",
        str(truth_csv),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        words = proc.stdout.readline().split()
        env = dict(w.split("=", 1) for w in words[1:])

        def truth():
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=10)
            with open(truth_csv) as f:
                return {int(r["device_us"]): int(r["host_ns"]) for r in csv.DictReader(f)}

        yield words[0], env, truth
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def simavr_model(ppm: float, start_us: int, seed: int):
    from visemecap.simulators.latency_relay import LatencyRelay
    from visemecap.simulators.simavr_metronome import (
        UNO_USB_IDS,
        simavr_metronome,
        toolchain_missing,
    )

    missing = toolchain_missing()
    if missing:
        sys.exit(f"metronome_sync: simavr: {missing}")
    with (
        simavr_metronome(start_us=start_us, ppm=ppm) as sim,
        LatencyRelay(sim.pty_path, usb_ids=UNO_USB_IDS, seed=seed) as relay,
    ):
        # truth: the LED's rising edge, at the host instant the pacing gives its CPU cycle
        yield (
            relay.port,
            {},
            lambda: {
                t.device_us_raw: (t.due_ns if t.due_ns >= 0 else t.host_ns)
                for t in sim.led_onsets()
            },
        )


def run_model(kind: str, ppm: float, a) -> dict:
    # the counter wraps 20 s + 80 % of the recording after power-up: during the recorded
    # beats whenever the lock takes from 20 s - 20 % to 20 s + 80 % of it (8-68 s for 60 s)
    start_us = COUNTER_MOD - int((20.0 + 0.8 * a.seconds) * 1e6)
    ctx = (
        simavr_model(ppm, start_us, a.seed)
        if kind == "simavr"
        else protocol_model(kind, ppm, start_us, a.seed)
    )
    beats, events = [], []
    with ctx as (port, env, truth_fn):
        os.environ.update(env)  # the model's USB ids, for transport = "auto"
        clock = ClockMap(
            lock_bound_ns=a.lock_bound_ms * 1e6, lock_horizon_s=TAKE_BEATS * 60.0 / a.tempo
        )
        link = MetronomeLink(
            port, clock=clock, on_beat=beats.append, on_event=lambda k, t, m: events.append(k)
        )
        t0 = time.monotonic()
        link.open()
        while not link.locked and time.monotonic() - t0 < a.lock_timeout:
            time.sleep(0.02)
        lock_s = time.monotonic() - t0 if link.locked else float("nan")
        bound_at_lock = clock.bound_ns()
        link.set_tempo(a.tempo)
        link.start()
        time.sleep(a.seconds)
        link.stop()
        time.sleep(0.1)
        transport = link.transport.describe()
        drift = clock.fit.drift_ppm
        link.close()
        for k in env:
            os.environ.pop(k, None)
        truth = truth_fn()
    matched = [b for b in beats if b.device_us in truth]
    err = np.array([abs(b.host_ns - truth[b.device_us]) for b in matched]) / 1e6
    bound = np.array([b.bound_ns for b in matched]) / 1e6
    wrapped = any(b.device_us_unwrapped >= COUNTER_MOD for b in matched) and any(
        b.device_us_unwrapped < COUNTER_MOD for b in matched
    )
    return {
        "err": err,
        "bound": bound,
        "n": len(matched),
        "n_beats": len(beats),
        "lock_s": lock_s,
        "bound_at_lock": bound_at_lock / 1e6,
        "wrapped": wrapped,
        "drift": drift,
        "transport": transport,
        "switched": events.count("metronome-transport") > 1,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--devices", nargs="+", choices=MODELS, default=list(MODELS))
    p.add_argument("--ppm", type=float, nargs="+", default=[150.0, 3000.0])
    p.add_argument("--seconds", type=float, default=60.0, help="recorded beats per model (60)")
    p.add_argument("--tempo", type=int, default=200, help="spm (default 200)")
    p.add_argument("--lock-bound-ms", type=float, default=0.5, help="lock threshold (0.5)")
    p.add_argument("--lock-timeout", type=float, default=90.0, help="give up waiting, s (90)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)

    worst = 0.0
    for kind in a.devices:
        for ppm in a.ppm:
            r = run_model(kind, ppm, a)
            load = "/".join(f"{x:.1f}" for x in os.getloadavg())
            name = {"uart": "UART 115200", "usb": "native USB", "pty": "bare pty"}.get(
                kind, "firmware in simavr"
            )
            if not r["n"]:
                print(f"metronome_sync {name} {ppm:+.0f} ppm: no beat matched the truth")
                worst = float("inf")
                continue
            worst = max(worst, float(r["err"].max()))
            print(
                f"metronome_sync {name} {ppm:+.0f} ppm: max |mapped - true| = "
                f"{r['err'].max():.3f} ms, median = {np.median(r['err']):.3f} ms over all "
                f"{r['n']}/{r['n_beats']} beats; "
                + (
                    f"lock {r['lock_s']:.1f} s"
                    if r["lock_s"] == r["lock_s"]
                    else f"no lock within {a.lock_timeout:g} s, recorded anyway"
                )
                + f" (bound {r['bound_at_lock']:.3f} ms), largest beat bound "
                f"{r['bound'].max():.3f} ms, "
                f"beats beyond their bound {int(np.sum(r['err'] > r['bound']))}; drift "
                f"{r['drift']:+.0f} ppm; {r['transport']}"
                f"{' (after a switch)' if r['switched'] else ''}; counter wrapped during the "
                f"beats: {'yes' if r['wrapped'] else 'no'}; load {load}"
            )
    print(
        f"metronome_sync goal max <= 0.5 ms: {'PASS' if worst <= 0.5 else 'FAIL'} ({worst:.3f} ms)"
    )
    print(f"metronome_sync moonshot max <= 0.2 ms: {'PASS' if worst <= 0.2 else 'FAIL'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

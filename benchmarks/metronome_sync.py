"""Beats mapped to host time against the truth, over a real pseudo-terminal.

A virtual metronome (``simulators.metronome``) runs at +150 ppm with 0.1-5 ms latency jitter
each way and a counter that wraps half-way through the run. Its device clock is a known line
in host ``CLOCK_MONOTONIC`` ns, so each beat's true host instant is exact. The rig's
``MetronomeLink`` syncs for ``--warmup`` seconds (as the daemon does before a session), starts
the metronome and maps every beat online with the clock fit current when the beat arrived.

Printed (one line per figure): max and median |mapped - true| for the link's estimator
("band", online), the same samples replayed through the least-squares estimator ("lsq",
online: each beat mapped with the samples received before it), the drift estimate, and the
goal check (max < 0.5 ms).

``--device simavr`` runs the real firmware in simavr via ``simulators/simavr_metronome.py``
(from the firmware engineer) instead of the virtual metronome.
"""

from __future__ import annotations

import argparse
import bisect
import importlib
import sys
import time
from contextlib import contextmanager

import numpy as np

from visemecap.rig.metronome.clock import fit_band, fit_clock
from visemecap.rig.metronome.link import MetronomeLink
from visemecap.rig.metronome.protocol import COUNTER_MOD


@contextmanager
def virtual_device(ppm: float, start_us: int, seed: int):
    from visemecap.simulators.metronome import VirtualMetronome

    sim = VirtualMetronome(ppm=ppm, jitter_ms=(0.1, 5.0), start_us=start_us, seed=seed)
    with sim:
        # truth: (raw device µs of the beat, host ns its device instant corresponds to)
        yield (
            sim.port,
            lambda: [(b.device_us, b.host_ns) for b in sim.truth],
            (f"virtual metronome {ppm:+.0f} ppm, 0.1-5 ms jitter"),
        )


@contextmanager
def simavr_device(ppm: float, start_us: int):
    try:
        mod = importlib.import_module("visemecap.simulators.simavr_metronome")
    except ImportError as exc:
        sys.exit(
            "metronome_sync: --device simavr needs simulators/simavr_metronome.py from the "
            f"firmware engineer: {exc}"
        )
    missing = mod.toolchain_missing()
    if missing:
        sys.exit(f"metronome_sync: --device simavr: {missing}")
    with mod.simavr_metronome(start_us=start_us, ppm=ppm) as dev:
        # truth: the LED's rising edge; its host instant is the one the real-time pacing
        # assigns to that CPU cycle (due_ns), or when the harness saw it if unpaced
        yield (
            dev.pty_path,
            lambda: [
                (t.device_us_raw, t.due_ns if t.due_ns >= 0 else t.host_ns)
                for t in dev.led_onsets()
            ],
            (f"firmware in simavr {ppm:+.0f} ppm"),
        )


def replay_online(samples, beats, fit, window: int) -> np.ndarray:
    """Map each beat with a fit over the last ``window`` samples received before it (ns)."""
    recv = [s.host_recv_ns for s in samples]  # when each sample became known
    out = np.full(len(beats), -1, dtype=np.int64)
    for i, b in enumerate(beats):
        k = bisect.bisect_left(recv, b.recv_ns)
        w = samples[max(0, k - window) : k]
        f = fit([s.lo_ns for s in w], [s.hi_ns for s in w], [s.device_us_unwrapped for s in w])
        if f is not None:
            out[i] = f.to_host_ns(b.device_us_unwrapped)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0, help="recorded run length (default 10)")
    p.add_argument("--ppm", type=float, default=150.0)
    p.add_argument("--tempo", type=int, default=120, help="spm (default 120)")
    p.add_argument("--warmup", type=float, default=10.0, help="sync seconds before START")
    p.add_argument("--device", choices=("virtual", "simavr"), default="virtual")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)

    # start the counter so that it wraps half-way through the recorded run
    start_us = COUNTER_MOD - int((a.warmup + a.minutes * 30.0) * 1e6)
    ctx = (
        virtual_device(a.ppm, start_us, a.seed)
        if a.device == "virtual"
        else simavr_device(a.ppm, start_us)
    )
    samples, beats = [], []
    with ctx as (port, truth_fn, label):
        link = MetronomeLink(port, on_beat=beats.append, on_sync=samples.append)
        link.open()
        time.sleep(a.warmup)
        link.set_tempo(a.tempo)
        link.start()
        time.sleep(a.minutes * 60.0)
        link.stop()
        time.sleep(0.1)
        drift = link.clock.fit.drift_ppm
        link.close()
        truth = dict(truth_fn())

    matched = [b for b in beats if b.device_us in truth and b.host_ns >= 0]
    true_ns = np.array([truth[b.device_us] for b in matched], dtype=np.int64)
    online = np.array([b.host_ns for b in matched], dtype=np.int64)
    lsq = replay_online(samples, matched, lambda s, r, d: fit_clock(s, r, d, keep=30), window=100)
    band_replay = replay_online(samples, matched, fit_band, window=link.clock.window)
    wrapped = any(b.device_us_unwrapped >= COUNTER_MOD for b in matched) and any(
        b.device_us_unwrapped < COUNTER_MOD for b in matched
    )
    n_lost = len(truth) - len(matched)
    desc = (
        f"{label}, {len(matched)} beats over {a.minutes:g} min at {a.tempo} spm, "
        f"counter wrapped: {'yes' if wrapped else 'no'}, beats not received: {n_lost}"
    )

    def line(name, mapped):
        ok = mapped >= 0
        err = np.abs(mapped[ok] - true_ns[ok]) / 1e6
        print(
            f"metronome_sync {name}: max |mapped - true| = {err.max():.3f} ms, "
            f"median = {np.median(err):.3f} ms ({desc})"
        )
        return err.max()

    worst = line("band (link, online)", online)
    line("band (replayed, online)", band_replay)
    line("lsq fastest-30-of-100 midpoints (replayed, online)", lsq)
    print(f"metronome_sync drift estimate: {drift:+.1f} ppm (true {a.ppm:+.0f} ppm)")
    print(f"metronome_sync goal max < 0.5 ms: {'PASS' if worst < 0.5 else 'FAIL'} ({worst:.3f} ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

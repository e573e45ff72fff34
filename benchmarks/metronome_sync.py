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

from rig.metronome.clock import fit_band, fit_clock
from rig.metronome.link import MetronomeLink
from rig.metronome.protocol import COUNTER_MOD


@contextmanager
def virtual_device(ppm: float, minutes: float, seed: int):
    from simulators.metronome import VirtualMetronome
    wrap_after_us = int(minutes * 60e6 / 2)          # wrap half-way through the run
    sim = VirtualMetronome(ppm=ppm, jitter_ms=(0.1, 5.0), start_us=COUNTER_MOD - wrap_after_us,
                           seed=seed)
    with sim:
        yield sim.port, lambda: [(b.device_us_unwrapped, b.host_ns) for b in sim.truth], (
            f"virtual metronome {ppm:+.0f} ppm, 0.1-5 ms jitter")


@contextmanager
def simavr_device():
    try:
        mod = importlib.import_module("simulators.simavr_metronome")
    except ImportError as exc:
        sys.exit("metronome_sync: --device simavr needs simulators/simavr_metronome.py from the "
                 f"firmware engineer (and gcc-avr + simavr installed): {exc}")
    factory = next((getattr(mod, n) for n in ("simavr_metronome", "SimavrMetronome", "run")
                    if hasattr(mod, n)), None)
    if factory is None:
        sys.exit("metronome_sync: simulators/simavr_metronome.py has no simavr_metronome() "
                 "context manager")
    with factory() as dev:
        port = next(getattr(dev, n) for n in ("pty_path", "port", "path") if hasattr(dev, n))

        def truth():
            edges = dev.led_edges() if hasattr(dev, "led_edges") else dev.truth
            out = []
            for e in edges:    # (device_us_unwrapped, host_ns) records or objects
                if isinstance(e, tuple):
                    out.append((int(e[0]), int(e[1])))
                else:
                    out.append((int(e.device_us_unwrapped), int(e.host_ns)))
            return out
        yield port, truth, "firmware in simavr"


def replay_online(samples, beats, fit, window: int) -> np.ndarray:
    """Map each beat with a fit over the last ``window`` samples received before it (ns)."""
    recv = [s.host_recv_ns for s in samples]
    out = np.full(len(beats), -1, dtype=np.int64)
    for i, b in enumerate(beats):
        k = bisect.bisect_left(recv, b.recv_ns)
        w = samples[max(0, k - window):k]
        f = fit([s.host_send_ns for s in w], [s.host_recv_ns for s in w],
                [s.device_us_unwrapped for s in w])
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

    ctx = virtual_device(a.ppm, a.minutes, a.seed) if a.device == "virtual" else simavr_device()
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

    matched = [b for b in beats if b.device_us_unwrapped in truth and b.host_ns >= 0]
    true_ns = np.array([truth[b.device_us_unwrapped] for b in matched], dtype=np.int64)
    online = np.array([b.host_ns for b in matched], dtype=np.int64)
    lsq = replay_online(samples, matched, lambda s, r, d: fit_clock(s, r, d, keep=30), window=100)
    band_replay = replay_online(samples, matched, fit_band, window=link.clock.window)
    wrapped = any(b.device_us_unwrapped >= COUNTER_MOD for b in matched) and any(
        b.device_us_unwrapped < COUNTER_MOD for b in matched)
    n_lost = len(truth) - len(matched)
    desc = (f"{label}, {len(matched)} beats over {a.minutes:g} min at {a.tempo} spm, "
            f"counter wrapped: {'yes' if wrapped else 'no'}, beats not received: {n_lost}")

    def line(name, mapped):
        ok = mapped >= 0
        err = np.abs(mapped[ok] - true_ns[ok]) / 1e6
        print(f"metronome_sync {name}: max |mapped - true| = {err.max():.3f} ms, "
              f"median = {np.median(err):.3f} ms ({desc})")
        return err.max()

    worst = line("band (link, online)", online)
    line("band (replayed, online)", band_replay)
    line("lsq fastest-30-of-100 midpoints (replayed, online)", lsq)
    print(f"metronome_sync drift estimate: {drift:+.1f} ppm (true {a.ppm:+.0f} ppm)"
          if a.device == "virtual" else f"metronome_sync drift estimate: {drift:+.1f} ppm")
    print(f"metronome_sync goal max < 0.5 ms: {'PASS' if worst < 0.5 else 'FAIL'} "
          f"({worst:.3f} ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

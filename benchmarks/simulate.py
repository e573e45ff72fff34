"""Time to simulate one speaker at one speed: the whole corpus (14 static, 1440 VCV, 50 word
takes) simulated and written as raw session + analysis files (goal: under 3 s on 2 cores).

Prints one line per figure. Median of --runs runs (default 3); the machine is shared and noisy,
so the CPU time of this process and the load average are printed beside the wall time.
"""

from __future__ import annotations

import sys
from pathlib import Path

# Run from anywhere; the repo root first, so benchmarks/calibration.py cannot shadow the package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from visemecap.simulators.corpus import simulate_session
from visemecap.toolkit.simulated_session import write_session


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--speaker", default="female")
    ap.add_argument("--speed", type=int, default=100)
    args = ap.parse_args()
    sim_s, write_s, total_s, cpu_s = [], [], [], []
    n_takes = 0
    for run in range(args.runs):
        with tempfile.TemporaryDirectory() as tmp:
            t0, c0 = time.perf_counter(), time.process_time()
            session = simulate_session(args.speaker, args.speed, seed=run)
            t1 = time.perf_counter()
            write_session(session, Path(tmp))
            t2 = time.perf_counter()
        n_takes = len(session.takes)
        sim_s.append(t1 - t0)
        write_s.append(t2 - t1)
        total_s.append(t2 - t0)
        cpu_s.append(time.process_time() - c0)
    med = statistics.median
    print(
        f"simulate {args.speaker} {args.speed} spm: {n_takes} takes simulated in "
        f"{med(sim_s):.2f} s (median of {args.runs})"
    )
    print(
        f"simulate {args.speaker} {args.speed} spm: raw + analysis files written in "
        f"{med(write_s):.2f} s"
    )
    print(
        f"simulate {args.speaker} {args.speed} spm: total {med(total_s):.2f} s wall, "
        f"{med(cpu_s):.2f} s CPU (goal < 3 s), {n_takes / med(total_s):.0f} takes/s; load average "
        + " ".join(f"{v:.1f}" for v in os.getloadavg())
    )


if __name__ == "__main__":
    main()

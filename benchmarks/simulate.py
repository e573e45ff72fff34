"""Time to simulate one speaker at one speed: the whole corpus (14 static, 1440 VCV, 50 word
takes) simulated and written as raw session + analysis files (goal: under 3 s on 2 cores).

Prints one line per figure. The speaker's compiled loops (numba) are called once first, on a
one-take session, so their compilation (or the loading of their cache) counts in no figure; that
first call is printed once. Then, in each of --runs runs: the previous implementation of the
speaker (tests/simulators/reference_speaker.py) and ours simulate the same sample of takes,
interleaved (the ratio previous / ours), and the whole session is simulated and written. Medians
of the runs; the machine is shared and noisy, so the CPU time of this process and the load
average are printed beside the wall times. The two files are also written again in each run,
interleaved, as ``write_session`` writes them and as it did before (the raw file take by take
with ``begin_take`` + ``end_take``, the rig's path, instead of whole with
``write_finished_takes``; the analysis file fsynced): the ratios previous / now.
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

import numpy as np
from numba.core.registry import CPUDispatcher

from tests.simulators.reference_speaker import ReferenceSpeaker
from visemecap.corpus import load_corpus
from visemecap.simulators import speaker_loops
from visemecap.simulators.corpus import simulate_session
from visemecap.simulators.speaker import SyntheticSpeaker
from visemecap.toolkit.simulated_session import (
    session_paths,
    write_analysis_file,
    write_raw_session,
    write_session,
)

CHUNK = 256  # plans per speak_many call, as simulate_session does


def sample_plans(sp: SyntheticSpeaker, speed_spm: int, every: int):
    """The session's plans, narrowed: every static viseme, every ``every``-th VCV item with all
    its repetitions, every word with all its repetitions."""
    corpus = sp.corpus
    plans = [sp.static_plan(v) for v in corpus.static_visemes]
    plans += [
        sp.vcv_plan(item, speed_spm, r)
        for item in corpus.vcv_items[::every]
        for r in range(1, corpus.repetitions + 1)
    ]
    plans += [
        sp.word_plan(w.sequence, speed_spm, r, w.text)
        for w in corpus.words
        for r in range(1, min(corpus.repetitions, corpus.word_repetitions) + 1)
    ]
    return plans


def speak_all(sp: SyntheticSpeaker, plans) -> tuple[float, list]:
    t0 = time.perf_counter()
    out = []
    for lo in range(0, len(plans), CHUNK):
        out += sp.speak_many(plans[lo : lo + CHUNK])
    return time.perf_counter() - t0, out


def write_files(session, folder: Path, previous: bool) -> tuple[float, float]:
    """Seconds to write the session's raw file and then its analysis file in ``folder``, as
    ``write_session`` does, or as it did before (``previous``: the raw file take by take, the
    analysis file fsynced)."""
    raw, analysis = session_paths(folder, session.speaker, session.speed_spm)
    t0 = time.perf_counter()
    write_raw_session(session, raw, take_by_take=previous)
    t1 = time.perf_counter()
    write_analysis_file(session, analysis, raw.name, fsync=previous)
    return t1 - t0, time.perf_counter() - t1


def first_call() -> str:
    """Call the compiled loops once (a one-take session) and say what it cost."""
    t0 = time.perf_counter()
    simulate_session("female", 100, seed=0, items=1, reps=1, plan=("vcv",))
    first_s = time.perf_counter() - t0
    loops = [f for f in vars(speaker_loops).values() if isinstance(f, CPUDispatcher)]
    compiled = sum(sum(f.stats.cache_misses.values()) for f in loops)
    how = (
        f"numba compiled {compiled} functions, cached for the next runs"
        if compiled
        else "numba loaded its cache"
    )
    return f"first one-take session {first_s:.2f} s ({how}), excluded from every figure"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--speaker", default="female")
    ap.add_argument("--speed", type=int, default=100)
    ap.add_argument(
        "--sample-every",
        type=int,
        default=8,
        help="the baseline's sample: every N-th VCV item (and every static and word take)",
    )
    args = ap.parse_args()
    label = f"simulate {args.speaker} {args.speed} spm"
    corpus = load_corpus()
    print(f"{label}: {first_call()}")
    ratio, ref_s, ours_s = [], [], []
    sim_s, write_s, total_s, cpu_s = [], [], [], []
    files_s = {p: ([], []) for p in (True, False)}  # previous? -> (raw s, analysis s)
    n_takes = n_sample = 0
    for run in range(args.runs):
        ours = SyntheticSpeaker(args.speaker, seed=run, corpus=corpus)
        ref = ReferenceSpeaker(args.speaker, seed=run, corpus=corpus)
        plans = sample_plans(ours, args.speed, args.sample_every)
        n_sample = len(plans)
        # interleaved, the order alternating between runs
        order = [(ref, ref_s), (ours, ours_s)][:: 1 if run % 2 == 0 else -1]
        got = {}
        for sp, times in order:
            seconds, got[sp] = speak_all(sp, plans)
            times.append(seconds)
        for a, b in zip(got[ours], got[ref]):
            if not (np.array_equal(a.pcs, b.pcs) and np.array_equal(a.instants_s, b.instants_s)):
                raise SystemExit(f"{label}: {a.plan.key} differs from the previous implementation")
        ratio.append(ref_s[-1] / ours_s[-1])
        with tempfile.TemporaryDirectory() as tmp:
            t0, c0 = time.perf_counter(), time.process_time()
            session = simulate_session(args.speaker, args.speed, seed=run, corpus=corpus)
            t1 = time.perf_counter()
            write_session(session, Path(tmp))
            t2 = time.perf_counter()
            cpu_s.append(time.process_time() - c0)
            for previous in (True, False)[:: 1 if run % 2 == 0 else -1]:
                folder = Path(tmp) / str(previous)
                folder.mkdir()
                for times, seconds in zip(
                    files_s[previous], write_files(session, folder, previous)
                ):
                    times.append(seconds)
        n_takes = len(session.takes)
        sim_s.append(t1 - t0)
        write_s.append(t2 - t1)
        total_s.append(t2 - t0)
    med = statistics.median
    load = " ".join(f"{v:.1f}" for v in os.getloadavg())
    print(
        f"{label}: previous / ours on a sample of {n_sample} takes: {med(ratio):.1f}x "
        f"(median of {args.runs}; previous {med(ref_s):.2f} s, ours {med(ours_s):.2f} s; "
        f"the same bits); load average {load}"
    )
    print(f"{label}: {n_takes} takes simulated in {med(sim_s):.2f} s (median of {args.runs})")
    for k, what in enumerate(("raw session file", "analysis file")):
        before, now = med(files_s[True][k]), med(files_s[False][k])
        print(
            f"{label}: {what} written in {now:.2f} s, previously {before:.2f} s: "
            f"{before / now:.1f}x (median of {args.runs}, interleaved); load average {load}"
        )
    print(f"{label}: raw + analysis files written in {med(write_s):.2f} s")
    print(
        f"{label}: total {med(total_s):.2f} s wall, {med(cpu_s):.2f} s CPU (goal < 3 s), "
        f"{n_takes / med(total_s):.0f} takes/s; load average {load}"
    )


if __name__ == "__main__":
    main()

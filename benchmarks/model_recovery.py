"""Model recovery: the whole chain (simulate, label, extract, evaluate) on every speaker
generator, and the matrix generator x finding of what the evaluation reports.

A generator is a speaker whose coarticulation is known (docs/speaker-model.md): where a finding
cannot be true of its data (e.g. "Type 3 < Type 2 < Type 1" on ``null-context``), a pipeline that
works must not report it. Each cell is the design-aware verdict (toolkit/evaluation/paired.py)
of the VCV set on PC1: holds / partly / reversed / n.s. / equivalent (differs for "≈").
Nothing is tuned here; the matrix is what the data gives.

    .venv/bin/python benchmarks/model_recovery.py [--reps 4] [--items N] [--speaker female]
        [--speed 100] [--generators a,b] [--parallel 2] [--workers N] [--data DIR]
        [--crossval]

``--parallel N`` runs N generators at a time, each in its own process with its evaluation in
that process (``--workers 1``): the baselines' fits are serial, so one generator alone keeps
one core busy while the other waits. ``--parallel 1`` runs them one after another, each with
``--workers`` evaluation processes.

Prints one line per generator (wall time per stage, CPU time), the matrix, the wall time in
all with the CPU time summed over generators, and the load average (the machine is shared).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import resource
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from functools import partial
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from visemecap.simulators.generators import GENERATORS  # noqa: E402
from visemecap.toolkit.evaluation.recovery import matrix, recover  # noqa: E402


def _cpu_seconds() -> float:
    """User + system CPU of this process and its finished children, s."""
    own, kids = (resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _recover_one(generator: str, root: Path, args, workers) -> tuple:
    """One generator's recovery, without its (large) evaluation, its VCV result rows and the
    CPU seconds it took (on a shared machine the wall time is mostly waiting for a core)."""
    cpu0 = _cpu_seconds()
    r = recover(
        generator,
        root,
        speaker=args.speaker,
        speed=args.speed,
        reps=args.reps,
        items=args.items,
        workers=workers,
        crossval=args.crossval,
    )
    n_rows = len(next(x for x in r.evaluation.results if x.set == "vcv").columns["rms"])
    return replace(r, evaluation=None), n_rows, _cpu_seconds() - cpu0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=4)
    ap.add_argument("--items", default=None, help="first N VCV items or names (default all 144)")
    ap.add_argument("--speaker", default="female")
    ap.add_argument("--speed", type=int, default=100)
    ap.add_argument("--generators", default=",".join(GENERATORS))
    ap.add_argument("--parallel", type=int, default=2, help="generators at a time (default 2)")
    ap.add_argument("--workers", type=int, default=None, help="with --parallel 1 only")
    ap.add_argument("--data", type=Path, default=None, help="keep the corpora in DIR")
    ap.add_argument("--crossval", action="store_true", help="also the leave-one-repetition-out set")
    args = ap.parse_args(argv)
    if args.parallel < 1:
        ap.error("--parallel must be at least 1")
    gens = [g.strip() for g in args.generators.split(",") if g.strip()]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.data or Path(tmp)
        if args.parallel == 1:
            runs = map(partial(_recover_one, root=root, args=args, workers=args.workers), gens)
            out = _print_stages(gens, runs)
        else:
            # fork: the workers inherit the imported modules; each evaluates in its own process
            ctx = multiprocessing.get_context("fork")
            with ProcessPoolExecutor(max_workers=args.parallel, mp_context=ctx) as pool:
                runs = pool.map(partial(_recover_one, root=root, args=args, workers=1), gens)
                out = _print_stages(gens, runs)
    total = time.perf_counter() - t0
    recoveries = [r for r, _n, _c in out]
    print()
    print(
        f"model recovery: {args.speaker} {args.speed} spm, reps {args.reps}, "
        f"{out[0][1]} result rows per generator; verdicts of the VCV set, PC1 (paired, by item)"
    )
    print(matrix(recoveries))
    if args.crossval:
        print()
        print("leave-one-repetition-out (vcv-loro), PC1:")
        print(matrix(recoveries, "vcv-loro"))
    print()
    print(
        f"model_recovery wall time, {len(gens)} generators, {args.parallel} at a time: "
        f"{total:.1f} s (goal < 300 s); CPU {sum(c for _r, _n, c in out):.1f} s"
    )
    print(f"load average (1, 5, 15 min): {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


def _print_stages(gens, runs) -> list:
    out = []
    for g, (r, n_rows, cpu) in zip(gens, runs):
        s = r.seconds
        print(
            f"{g}: simulate {s['simulate']:.1f} s, label+extract {s['label+extract']:.1f} s, "
            f"evaluate {s['evaluate']:.1f} s, total {s['total']:.1f} s (CPU {cpu:.1f} s)",
            flush=True,
        )
        out.append((r, n_rows, cpu))
    return out


if __name__ == "__main__":
    raise SystemExit(main())

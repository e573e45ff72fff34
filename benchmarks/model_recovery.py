"""Model recovery: the whole chain (simulate, label, extract, evaluate) on every speaker
generator, and the matrix generator x finding of what the evaluation reports.

A generator is a speaker whose coarticulation is known (docs/speaker-model.md): where a finding
cannot be true of its data (e.g. "Type 3 < Type 2 < Type 1" on ``null-context``), a pipeline that
works must not report it. Each cell is the design-aware verdict (toolkit/evaluation/paired.py)
of the VCV set on PC1: holds / partly / reversed / n.s. / equivalent (differs for "≈").
Nothing is tuned here; the matrix is what the data gives.

    .venv/bin/python benchmarks/model_recovery.py [--reps 4] [--items N] [--speaker female]
        [--speed 100] [--generators a,b] [--workers N] [--data DIR] [--crossval]

Prints the matrix, then one line per figure: wall time per generator and in all, and the load
average (the machine is shared).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from visemecap.simulators.generators import GENERATORS  # noqa: E402
from visemecap.toolkit.evaluation.recovery import matrix, recover  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=4)
    ap.add_argument("--items", default=None, help="first N VCV items or names (default all 144)")
    ap.add_argument("--speaker", default="female")
    ap.add_argument("--speed", type=int, default=100)
    ap.add_argument("--generators", default=",".join(GENERATORS))
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--data", type=Path, default=None, help="keep the corpora in DIR")
    ap.add_argument("--crossval", action="store_true", help="also the leave-one-repetition-out set")
    args = ap.parse_args(argv)
    gens = [g.strip() for g in args.generators.split(",") if g.strip()]
    t0 = time.perf_counter()
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        root = args.data or Path(tmp)
        for g in gens:
            r = recover(
                g,
                root,
                speaker=args.speaker,
                speed=args.speed,
                reps=args.reps,
                items=args.items,
                workers=args.workers,
                crossval=args.crossval,
            )
            out.append(r)
            s = r.seconds
            print(
                f"{g}: simulate {s['simulate']:.1f} s, label+extract {s['label+extract']:.1f} s, "
                f"evaluate {s['evaluate']:.1f} s, total {s['total']:.1f} s",
                flush=True,
            )
    total = time.perf_counter() - t0
    n_takes = sum(
        len(next(x for x in r.evaluation.results if x.set == "vcv").columns["rms"]) for r in out[:1]
    )
    print()
    print(
        f"model recovery: {args.speaker} {args.speed} spm, reps {args.reps}, "
        f"{n_takes} result rows per generator; verdicts of the VCV set, PC1 (paired, by item)"
    )
    print(matrix(out))
    if args.crossval:
        print()
        print("leave-one-repetition-out (vcv-loro), PC1:")
        print(matrix(out, "vcv-loro"))
    print()
    print(f"model_recovery wall time, {len(gens)} generators: {total:.1f} s (goal < 300 s)")
    print(f"load average (1, 5, 15 min): {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

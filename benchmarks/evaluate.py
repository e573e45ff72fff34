"""Time of the full VCV evaluation: 16 experiments x 1440 takes x 2 speakers x 2 speeds, PC1
(goal: under 60 s on a 2-core machine).

Set-up, not timed: simulate the four corpora (``simulators.corpus.simulate_session``), label
them (``toolkit labels auto``) and extract their libraries (``toolkit extract``). ``--data DIR``
keeps them in DIR and reuses them on the next run. Timed:
:func:`toolkit.evaluation.run.evaluate` — reading the four analysis files, every synthesis and
comparison, and the statistics (Levene, ANOVA, Tukey HSD). Prints one line per figure; the
machine is shared, so the CPU time and the load average are printed too.

    .venv/bin/python benchmarks/evaluate.py [--data DIR] [--workers N] [--runs R] [--profile]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

from visemecap.simulators.corpus import simulate_session
from visemecap.toolkit.analysis_file import AnalysisFile
from visemecap.toolkit.cli import main as toolkit_main
from visemecap.toolkit.evaluation.experiments import ALL_EXPERIMENTS, TABLE4, EvaluationSettings
from visemecap.toolkit.evaluation.parallel import default_workers
from visemecap.toolkit.evaluation.run import Options, evaluate
from visemecap.toolkit.simulated_session import session_paths, write_session

SESSIONS = (("female", 100), ("female", 200), ("male", 100), ("male", 200))


def prepare(data: Path) -> list[Path]:
    """Simulated, labelled and extracted analysis files in ``data`` (made once)."""
    paths = []
    for speaker, speed in SESSIONS:
        raw, ana = session_paths(data, speaker, speed)
        if not ana.exists():
            t0 = time.perf_counter()
            write_session(simulate_session(speaker, speed, plan=("static", "vcv")), data)
            print(
                f"# set-up: simulated {speaker} {speed} spm in {time.perf_counter() - t0:.0f} s",
                file=sys.stderr,
            )
        with AnalysisFile.open(ana) as a:
            labelled = any(True for _ in a.iter_labels())
            has_library = a.read_library() is not None
        if not labelled and toolkit_main(["labels", "auto", str(ana)]) != 0:
            raise SystemExit(f"toolkit labels auto {ana} failed")
        if (
            not has_library
            and toolkit_main(
                ["extract", str(ana), "--force", "--out", str(ana.with_suffix(".library.json"))]
            )
            != 0
        ):
            raise SystemExit(f"toolkit extract {ana} failed")
        paths.append(ana)
    return paths


def cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help="folder for the corpora (kept)")
    ap.add_argument("--workers", type=int, default=default_workers())
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--profile", action="store_true", help="pyinstrument profile (1 worker)")
    ap.add_argument(
        "--baselines",
        action="store_true",
        help="also the baselines 16-24 (their fits included in the time)",
    )
    args = ap.parse_args()
    tmp = None
    data = args.data
    if data is None:
        tmp = tempfile.TemporaryDirectory()
        data = Path(tmp.name)
    data.mkdir(parents=True, exist_ok=True)
    paths = prepare(data)
    # Table 4's 16 experiments, as the goal was set (the baselines are timed by --baselines)
    experiments = ALL_EXPERIMENTS if args.baselines else TABLE4
    options = Options(
        settings=EvaluationSettings(pcs=(0,), experiments=experiments),
        words=False,
        workers=args.workers,
    )
    walls, cpus, evs = [], [], []
    for _ in range(args.runs):
        if args.profile:
            from pyinstrument import Profiler

            prof = Profiler()
            prof.start()
            options = Options(settings=options.settings, words=False, workers=1)
        c0, t0 = cpu_seconds(), time.perf_counter()
        ev = evaluate(paths, options)
        walls.append(time.perf_counter() - t0)
        cpus.append(cpu_seconds() - c0)
        evs.append(ev)
        if args.profile:
            prof.stop()
            print(prof.output_text(unicode=False, color=False), file=sys.stderr)
    ev = evs[-1]
    n = ev.n_takes
    wall = statistics.median(walls)
    rows = sum(len(r.columns["rms"]) for r in ev.results)
    t = ev.timings
    load = os.getloadavg()[0]
    print(
        f"evaluate VCV: {n} takes x 16 experiments, PC1, {len(paths)} sessions: "
        f"wall {wall:.1f} s (goal < 60 s; median of {len(walls)})"
    )
    print(f"evaluate VCV: {n / wall:.0f} takes/s, {rows / wall:.0f} syntheses/s")
    print(
        f"evaluate VCV: stages load {t['load']:.1f} s, synthesis {t['synthesis']:.1f} s, "
        f"statistics {t['statistics']:.1f} s; CPU {statistics.median(cpus):.1f} s "
        f"(process + workers), {options.workers} workers, load average {load:.1f}"
    )
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()

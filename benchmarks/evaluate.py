"""Time of the full VCV evaluation: 16 experiments x 1440 takes x 2 speakers x 2 speeds, PC1
(goal: under 10 s on a 2-core machine).

Set-up, not timed: simulate the four corpora (``simulators.corpus.simulate_session``), label
them (``toolkit labels auto``) and extract their libraries (``toolkit extract``). ``--data DIR``
keeps them in DIR and reuses them on the next run. Timed:
:func:`toolkit.evaluation.run.evaluate` — reading the four analysis files, every synthesis and
comparison, and the statistics (Levene, ANOVA, Tukey HSD). Prints one line per figure; the
machine is shared, so the CPU time and the load average are printed too.

Baseline in the same run: the previous implementation on a sample (every SAMPLE_STEP-th job,
in this process): the take-by-take synthesis (``evaluate_job(batched=False)``) with one call into
dtaidistance's C DTW per curve, against the batched synthesis and the compiled DTW, and
SciPy's ``tukey_hsd`` against the vectorised studentized range on every set; the rows must be
the same (statuses and gammas identical, numbers within ROW_RTOL) and so must
the printed statistics tables (p-values within 1e-9).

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

import numpy as np

from visemecap.simulators.corpus import simulate_session
from visemecap.toolkit.analysis_file import AnalysisFile
from visemecap.toolkit.cli import main as toolkit_main
from visemecap.toolkit.evaluation.dtw import dtw_distances
from visemecap.toolkit.evaluation.experiments import (
    ALL_EXPERIMENTS,
    TABLE4,
    EvaluationSettings,
    evaluate_job,
)
from visemecap.toolkit.evaluation.parallel import default_workers
from visemecap.toolkit.evaluation.run import Options, build_jobs, evaluate
from visemecap.toolkit.evaluation.stats import PairComparison, format_p, tukey
from visemecap.toolkit.simulated_session import session_paths, write_session
from visemecap.toolkit.synthesis.stacked import compile_synthesis

SESSIONS = (("female", 100), ("female", 200), ("male", 100), ("male", 200))
SAMPLE_STEP = 10  # every 10th job of the evaluation for the comparison with the previous code
#: the two paths reach the same QP optima (objectives within ~1e-12); the curves, and the RMS,
#: correlation and DTW computed from them, differ by a few 1e-9 at most, along the directions
#: in which the objective is flat (mu = 1e-6)
ROW_RTOL = 1e-8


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


def scipy_tukey(names, groups, confidence=0.95):
    """The previous Tukey HSD: ``scipy.stats.tukey_hsd`` (nquad per pair, both triangles)."""
    import warnings

    from scipy import stats as sps
    from scipy.integrate import IntegrationWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IntegrationWarning)
        res = sps.tukey_hsd(*groups)
        ci = res.confidence_interval(confidence_level=confidence)
    k = len(names)
    return tuple(
        PairComparison(
            names[i],
            names[j],
            float(res.statistic[i, j]),
            float(ci.low[i, j]),
            float(ci.high[i, j]),
            float(res.pvalue[i, j]),
        )
        for i in range(k)
        for j in range(i + 1, k)
    )


def compare_rows(old, new) -> tuple[bool, float, int, int]:
    """Same rows? Statuses, ids and gammas identical and the numbers within ROW_RTOL; the
    largest relative difference of the numbers, and how many number cells of ``rms.csv``
    (printed with 6 significant digits) differ, of how many."""
    same, worst, printed, cells = old.errors == new.errors, 0.0, 0, 0
    for name, a in old.columns.items():
        b = new.columns[name]
        if a.dtype == object or a.dtype.kind == "i" or name == "gamma":
            same &= bool(np.array_equal(a, b, equal_nan=a.dtype != object))
            continue
        ok = np.isfinite(a)
        same &= bool(np.array_equal(ok, np.isfinite(b)))
        if ok.any():
            d = np.abs(a[ok] - b[ok]) / np.maximum(np.abs(a[ok]), 1e-12)
            worst = max(worst, float(d.max()))
            printed += sum(f"{x:.6g}" != f"{y:.6g}" for x, y in zip(a[ok], b[ok]))
            cells += int(ok.sum())
    return same and worst <= ROW_RTOL, worst, printed, cells


def dtaidistance_columns(synthetic, recorded, window):
    """The previous DTW: one call into dtaidistance's C per curve (band ``window``, pruning)."""
    from dtaidistance import dtw_cc
    from dtaidistance.dtw import DTWSettings

    kw = DTWSettings(window=max(window, 1), use_pruning=True).c_kwargs()
    return np.array(
        [
            dtw_cc.distance(
                np.ascontiguousarray(synthetic[:, j]), np.ascontiguousarray(recorded[:, j]), **kw
            )
            for j in range(synthetic.shape[1])
        ]
    )


def previous_evaluate_job(job):
    """The previous implementation of a job: take-by-take synthesis, dtaidistance's DTW."""
    from visemecap.toolkit.evaluation import experiments

    ours = experiments.dtw_distances
    experiments.dtw_distances = dtaidistance_columns
    try:
        return evaluate_job(job, batched=False)
    finally:
        experiments.dtw_distances = ours


def previous_on_sample(paths, options, ev) -> None:
    """The previous implementation against this one on a sample (see module docstring)."""
    from visemecap.toolkit.evaluation.inputs import load_session

    st = options.settings
    sessions = [load_session(p, st.pcs, st.gamma_percentile) for p in paths]
    jobs = build_jobs(sessions, options)[::SAMPLE_STEP]
    cpu_old, cpu_new, same, worst, printed, cells = 0.0, 0.0, True, 0.0, 0, 0
    blocks = []
    for job in jobs:
        c0 = time.process_time()
        old = previous_evaluate_job(job)
        c1 = time.process_time()
        new = evaluate_job(job)
        c2 = time.process_time()
        cpu_old, cpu_new = cpu_old + c1 - c0, cpu_new + c2 - c1
        ok, d, p, c = compare_rows(old, new)
        same, worst, printed, cells = same and ok, max(worst, d), printed + p, cells + c
        blocks.append(new)
    n_takes = sum(len(j.takes) for j in jobs)
    print(
        f"evaluate VCV vs previous implementation (take-by-take synthesis, dtaidistance's DTW "
        f"per curve) on {len(jobs)} jobs "
        f"({n_takes} takes): CPU {cpu_old:.2f} s previous, {cpu_new:.2f} s ours, "
        f"previous/ours {cpu_old / cpu_new:.2f}x; rows {'the same' if same else 'DIFFERENT'} "
        f"(statuses and gammas identical, largest relative difference {worst:.1e}, goal <= "
        f"{ROW_RTOL:g}; {printed} of {cells} numbers differ at 6 significant digits); load "
        f"average {os.getloadavg()[0]:.1f}"
    )
    # the statistics of every set of the timed run (full sets): SciPy's Tukey HSD against ours
    t_old = t_new = 0.0
    d_p = d_ci = 0.0
    tables_same = True
    for r in ev.results:
        cols = r.columns
        m = (cols["pc"] == 1) & np.isin(cols["experiment"], TABLE4) & np.isfinite(cols["rms"])
        names = sorted(int(e) for e in np.unique(cols["experiment"][m]))
        groups = [cols["rms"][m & (cols["experiment"] == e)] for e in names]
        c0 = time.process_time()
        ref = scipy_tukey(names, groups)
        c1 = time.process_time()
        ours = tukey(names, groups)
        c2 = time.process_time()
        t_old, t_new = t_old + c1 - c0, t_new + c2 - c1
        for a, b in zip(ref, ours):
            d_p = max(d_p, abs(a.p - b.p))
            d_ci = max(d_ci, abs(a.ci_low - b.ci_low), abs(a.ci_high - b.ci_high))
            tables_same &= (a.a, a.b, a.diff, format_p(a.p), a.significant()) == (
                b.a,
                b.b,
                b.diff,
                format_p(b.p),
                b.significant(),
            )
    print(
        f"Tukey HSD vs previous implementation (scipy.stats.tukey_hsd) on {len(ev.results)} "
        f"sets: CPU {t_old:.2f} s previous, {t_new:.3f} s ours, previous/ours "
        f"{t_old / max(t_new, 1e-9):.0f}x; largest p difference {d_p:.1e}, interval "
        f"{d_ci:.1e} (goal < 1e-9); tables {'identical' if tables_same else 'DIFFERENT'}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help="folder for the corpora (kept)")
    ap.add_argument("--workers", type=int, default=default_workers())
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--profile", action="store_true", help="pyinstrument profile (1 worker)")
    ap.add_argument(
        "--no-previous",
        action="store_true",
        help="skip the comparison with the previous implementation on a sample",
    )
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
    # the compiled DTW and synthesis loops are compiled (or read from numba's cache) before the
    # clock starts; the forked workers inherit them
    dtw_distances(np.zeros((2, 1)), np.zeros((2, 1)), 1)
    compile_synthesis()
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
        f"wall {wall:.1f} s (goal < 10 s; median of {len(walls)})"
    )
    print(f"evaluate VCV: {n / wall:.0f} takes/s, {rows / wall:.0f} syntheses/s")
    print(
        f"evaluate VCV: stages load {t['load']:.1f} s, synthesis {t['synthesis']:.1f} s, "
        f"statistics {t['statistics']:.1f} s; CPU {statistics.median(cpus):.1f} s "
        f"(process + workers), {options.workers} workers, load average {load:.1f}"
    )
    if not args.no_previous:
        previous_on_sample(paths, options, ev)
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()

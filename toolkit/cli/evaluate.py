"""``toolkit evaluate``: the paper's Section 5 evaluation of analysis files, with a report."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from visemecap.errors import InputError
from visemecap.progress import add_quiet_option, progress


def register(sub) -> None:
    p = sub.add_parser(
        "evaluate",
        description="Synthesise every labelled VCV take (and the Table 6 word takes) of each "
        "analysis file with the 16 experiments of the paper's Table 4 and the baselines "
        "beyond it (the interpolating spline, Cohen-Massaro dominance functions, task "
        "dynamics; configs/experiments.toml), compare the "
        "synthetic curves with the recorded ones (RMS, Pearson r, DTW), test the "
        "differences (classic Levene, one-way ANOVA, Tukey HSD) and write "
        "DIR/report.md, DIR/report.html (self-contained), DIR/rms.csv, "
        "DIR/stats.csv, DIR/tukey.csv, DIR/status.csv and the figures (PNG). Each "
        "analysis file is one speaker at one speed and must hold labels ('toolkit "
        "label') and a viseme library ('toolkit extract'). Exit codes: 0 ok, 3 bad "
        "input.",
    )
    p.add_argument(
        "analysis",
        nargs="+",
        type=Path,
        metavar="ANALYSIS",
        help="analysis files (one per speaker and speed)",
    )
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="report folder (created)")
    p.add_argument(
        "--pcs",
        default="1",
        metavar="1|all|LIST",
        help="PCs to evaluate: 1 (default, as in the paper), all (the 7), or e.g. 1,2,3",
    )
    p.add_argument(
        "--experiments",
        default="all",
        metavar="all|LIST",
        help="experiments to run (default all: Table 4's 0-15 and the baselines 16-24 of "
        "configs/experiments.toml), e.g. 0,9,12,19",
    )
    p.add_argument(
        "--crossval",
        action="store_true",
        help="also evaluate with leave-one-repetition-out libraries (out of sample)",
    )
    p.add_argument(
        "--loco",
        action="store_true",
        help="also evaluate leave-contexts-out: each VCV item with a library extracted without "
        "it (4 folds of items); its Type 3 and 4 cells come from coarser data",
    )
    p.add_argument(
        "--cross-speaker",
        action="store_true",
        help="also synthesise each speaker's takes with the other speaker's library "
        "at the same speed",
    )
    p.add_argument(
        "--cross-speed",
        action="store_true",
        help="also synthesise each session's takes with the same speaker's library at the "
        "other speed(s)",
    )
    p.add_argument("--no-words", action="store_true", help="skip the Table 6 word evaluation")
    p.add_argument(
        "--no-ablation",
        action="store_true",
        help="skip the report's ablation and sensitivity table (experiments 4, 6, 7, 9 on "
        "every 6th VCV take without Eq. 2.7 and/or Eq. 2.6; the constraint experiments 7 and "
        "9 over Eq. 2.7 x gamma percentile x mu x knots per gap)",
    )
    p.add_argument(
        "--gamma",
        default="data",
        metavar="data|auto|VALUE",
        help="global acceleration limit: data (default: 95th percentile of the "
        "speaker's recorded |S''|, raised where a take needs more), auto "
        "(smallest feasible per take), or a number in units/s²",
    )
    p.add_argument(
        "--span",
        choices=("take", "utterance"),
        default="take",
        help="take (default): curves over the whole take, at rest in the neutral "
        "face at both ends, compared on every frame; utterance: from the first "
        "to the last labelled instant, at rest on those targets",
    )
    p.add_argument("--mu", type=float, default=1e-6, help="smoothness weight (default 1e-6)")
    p.add_argument(
        "--target-accel",
        choices=("as-printed", "zero-velocity", "off"),
        default="as-printed",
        help="Eq. 2.7 in the constraint experiments: as-printed (default: S''=0 at every "
        "target), zero-velocity (S'=0 at every target instead: a turning point there) or off "
        "(no condition at the targets)",
    )
    p.add_argument(
        "--store",
        action="store_true",
        help="also store the results in each analysis file (tables evaluation/<set>)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local worker processes (default: one per core; 1 = no subprocesses)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run on a Dask distributed cluster, e.g. tcp://10.0.0.5:8786 (same "
        "results as the local run)",
    )
    p.add_argument(
        "--figure-item",
        default="aNa",
        metavar="ITEM",
        help="VCV item of the recorded-vs-synthetic figure (default aNa: 'taNat')",
    )
    p.add_argument(
        "--figure-experiments",
        default="0,12,9",
        metavar="LIST",
        help="experiments in that figure (default 0,12,9 as in the paper's Figure 5)",
    )
    add_quiet_option(p)
    p.set_defaults(func=run)


def _int_list(text: str, what: str, lo: int, hi: int) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise InputError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if not values or any(not lo <= v <= hi for v in values):
        raise InputError(f"{what}: numbers from {lo} to {hi} expected, got {text!r}")
    return values


def _experiment_list(text: str, what: str) -> tuple[int, ...]:
    from visemecap.toolkit.evaluation.experiments import ALL_EXPERIMENTS

    if text.strip().lower() == "all":
        return ALL_EXPERIMENTS
    values = _int_list(text, what, 0, max(ALL_EXPERIMENTS))
    unknown = [v for v in values if v not in ALL_EXPERIMENTS]
    if unknown:
        raise InputError(f"{what}: no experiment {unknown[0]} (known: 0-{max(ALL_EXPERIMENTS)})")
    return values


def parse_pcs(text: str) -> tuple[int, ...]:
    """'1' -> (0,), 'all' -> (0..6), '1,3' -> (0, 2): 0-based."""
    if text.strip().lower() == "all":
        return tuple(range(7))
    return tuple(v - 1 for v in _int_list(text, "--pcs", 1, 7))


def parse_gamma(text: str):
    if text in ("data", "auto"):
        return text
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"--gamma: 'data', 'auto' or a number, got {text!r}") from None
    if not value > 0:
        raise InputError(f"--gamma must be positive, got {value}")
    return value


def run(args) -> int:
    from visemecap.toolkit.evaluation.experiments import EvaluationSettings
    from visemecap.toolkit.evaluation.report import write_report
    from visemecap.toolkit.evaluation.run import Options, evaluate

    experiments = _experiment_list(args.experiments, "--experiments")
    if args.workers is not None and args.workers < 1:
        raise InputError("--workers must be at least 1")
    settings = EvaluationSettings(
        pcs=parse_pcs(args.pcs),
        experiments=experiments,
        gamma_rule=parse_gamma(args.gamma),
        mu=args.mu,
        span=args.span,
        target_accel=args.target_accel,
    )
    options = Options(
        settings=settings,
        words=not args.no_words,
        crossval=args.crossval,
        loco=args.loco,
        cross_speaker=args.cross_speaker,
        cross_speed=args.cross_speed,
        workers=args.workers,
        scheduler=args.scheduler,
        ablation=not args.no_ablation,
    )
    if args.out.exists() and not args.out.is_dir():
        raise InputError(f"{args.out} exists and is not a folder")
    from tqdm import tqdm

    tqdm.monitor_interval = 0  # no monitor thread: the local workers are forked
    bar = progress(total=1, desc="evaluating", unit="take", leave=False, quiet=args.quiet)

    def report(done, total):
        bar.total = total
        bar.n = done
        bar.refresh()

    t0 = time.perf_counter()
    try:
        ev = evaluate(args.analysis, options, report)
    finally:
        bar.close()
    t1 = time.perf_counter()
    paths = write_report(
        ev,
        args.out,
        args.figure_item,
        _experiment_list(args.figure_experiments, "--figure-experiments"),
    )
    if args.store:
        from visemecap.toolkit.evaluation.inputs import store_results

        for s in ev.sessions:
            mine = [
                r
                for r in ev.results
                if r.speaker == s.speaker and abs(r.speed_spm - s.speed_spm) < 1e-9
            ]
            names = store_results(s.path, mine, settings.describe())
            print(f"stored {', '.join(names)} in {s.path}")
    t2 = time.perf_counter()
    print(
        f"evaluated {ev.n_takes} takes x {len(experiments)} experiments x "
        f"{len(settings.pcs)} PC(s) in {t1 - t0:.1f} s; report written in {t2 - t1:.1f} s"
    )
    n_err = sum(len(e) for e in ev.errors.values())
    if n_err:
        print(
            f"warning: {n_err} takes could not be evaluated (listed in the report)", file=sys.stderr
        )
    print(f"report: {paths['report.html']}")
    print(f"        {paths['report.md']}")
    return 0

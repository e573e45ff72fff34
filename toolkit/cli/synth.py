"""``toolkit synth``: synthesise a trajectory with the constraint-based coarticulation model.

Two sources of targets:

* ``--targets targets.csv`` (explicit key poses, one PC): columns ``time_s,centre,min,max`` and
  optionally ``a`` (over/under-articulation in [-1, 1]) and ``label``. The curve starts and ends
  at rest at the first and last centre unless ``--start-value`` / ``--end-value`` say otherwise.
* ``--library FILE --word W --experiment N --speed S``: targets from a viseme library built by
  ``toolkit extract`` with the target rules of the paper, for a Table 4 experiment.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from visemecap import __version__
from visemecap.errors import InputError, UsageError
from visemecap.frame_rate import NOMINAL_FPS
from visemecap.outputs import check_outputs, is_stdout, output_file
from visemecap.toolkit import synth_exports

REQUIRED = ("time_s", "centre", "min", "max")
REST_S = 0.5  # --library: at least this long at rest before the first and after the last viseme


def register(sub):
    p = sub.add_parser(
        "synth",
        description="Synthesise a smooth trajectory through viseme targets with the paper's "
        "constraint-based coarticulation model, solved exactly as a QP. Exit codes: "
        "0 ok, 3 bad input (e.g. a malformed CSV), 4 infeasible constraints (the "
        "message names the conflicting constraint groups and targets).",
    )
    src = p.add_argument_group("targets (one of)")
    src.add_argument(
        "--targets",
        type=Path,
        metavar="CSV",
        help="explicit targets: columns time_s,centre,min,max[,a][,label]; one PC",
    )
    src.add_argument(
        "--library",
        type=Path,
        metavar="FILE",
        help="analysis file holding a viseme library (toolkit extract), or a "
        "library JSON document; needs --word, --experiment, --speed",
    )
    src.add_argument("--word", help="word in viseme notation, e.g. JiBeKiRoNa (with --library)")
    src.add_argument(
        "--experiment", type=int, help="Table 4 experiment number 0-15 (with --library)"
    )
    src.add_argument(
        "--speed", type=int, help="speaking rate, syllables per minute (with --library)"
    )
    out = p.add_argument_group("output")
    out.add_argument(
        "--out",
        type=Path,
        metavar="JSON",
        help="curve file: degree, knots, control points per PC, targets, bounds, "
        "gamma, mu, constraints and solver status ('-': standard output)",
    )
    out.add_argument(
        "--csv",
        type=Path,
        help="the curve sampled at --fps: time_s and one column "
        "per PC (plus velocity and acceleration for one PC) ('-': standard output)",
    )
    out.add_argument(
        "--fps",
        type=float,
        default=NOMINAL_FPS,
        help="sampling rate of --csv (default %(default)g)",
    )
    out.add_argument(
        "--plot",
        type=Path,
        metavar="PNG",
        help="plot of the curve, targets and ranges, a .png file ('-': standard output)",
    )
    synth_exports.add_arguments(out)
    out.add_argument(
        "--force",
        action="store_true",
        help="replace existing --out/--csv/--plot/--cues/--c3d/--gltf files (never an input, "
        "never through a symbolic link)",
    )
    m = p.add_argument_group("model")
    m.add_argument(
        "--gamma",
        default=None,
        metavar="VALUE|auto|none",
        help="global acceleration limit (units/s²); 'auto' = smallest feasible; "
        "'none' = no global limit. Default: none for --targets; for --library "
        "the 95th percentile of |S''| of the file's VCV takes at --speed "
        "(auto for a bare library JSON)",
    )
    m.add_argument("--mu", type=float, default=1e-6, help="smoothness weight (default 1e-6)")
    m.add_argument(
        "--start-value",
        type=float,
        help="value at the start (default: first centre; --library: the static NEUTRAL pose)",
    )
    m.add_argument(
        "--end-value",
        type=float,
        help="value at the end (default: last centre; --library: NEUTRAL)",
    )
    m.add_argument(
        "--no-boundary", action="store_true", help="drop the boundary constraints (Table 1)"
    )
    m.add_argument("--no-ranges", action="store_true", help="drop the range constraints (Eq. 2.4)")
    m.add_argument(
        "--no-zero-accel", action="store_true", help="drop zero acceleration at targets (Eq. 2.7)"
    )
    m.add_argument("--knots-per-gap", type=int, default=2, help="knots between targets (default 2)")
    m.add_argument(
        "--solver",
        default="daqp",
        choices=("daqp", "slsqp", "paper"),
        help="daqp (exact, default) or a reference: slsqp, paper (Eq. 2.8-2.10)",
    )
    p.set_defaults(func=run)


def read_targets_csv(path: Path):
    """Targets (one PC) from a CSV; InputError naming the line and column on bad content."""
    from visemecap.toolkit.synthesis import Targets

    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{path}: no such targets file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read targets file ({exc})") from None
    reader = csv.DictReader(text.splitlines())
    header = [h.strip() for h in (reader.fieldnames or [])]
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise InputError(
            f"{path}: missing column(s) {', '.join(missing)}; expected a header "
            f"line 'time_s,centre,min,max' (optional: a, label), got {header or 'nothing'}"
        )
    cols = {c: [] for c in REQUIRED + ("a",)}
    labels = []
    for line, row in enumerate(reader, start=2):
        row = {(k or "").strip(): (v or "").strip() for k, v in row.items()}
        for c in REQUIRED + (("a",) if "a" in header else ()):
            try:
                value = float(row[c]) if row[c] != "" or c != "a" else 0.0
            except ValueError:
                raise InputError(
                    f"{path}, line {line}: column '{c}' is {row[c]!r}, not a number"
                ) from None
            if not math.isfinite(value):
                raise InputError(f"{path}, line {line}: column '{c}' is not finite")
            cols[c].append(value)
        labels.append(row.get("label", ""))
    if not cols["time_s"]:
        raise InputError(f"{path}: no targets (the file has a header but no rows)")
    a = cols["a"] if "a" in header else None
    return Targets(
        np.array(cols["time_s"]),
        np.array(cols["centre"]),
        np.array(cols["min"]),
        np.array(cols["max"]),
        a=None if a is None else np.array(a),
        labels=tuple(labels) if any(labels) else None,
    )


def parse_gamma(text: str | None, default: str | None):
    value = default if text is None else text.strip().lower()
    if value in (None, "none"):
        return None
    if value == "auto":
        return "auto"
    try:
        g = float(value)
    except ValueError:
        raise InputError(f"--gamma must be a number, 'auto' or 'none', got {text!r}") from None
    if not (g >= 0 and math.isfinite(g)):
        raise InputError(f"--gamma must be >= 0, got {text!r}")
    return g


def load_library(path: Path):
    """A VisemeLibrary from a library JSON document or an analysis file, and (for an analysis
    file) its VCV take curves, used for the data-driven gamma."""
    from visemecap.toolkit.extraction.library import VisemeLibrary

    if not path.exists():
        raise InputError(f"{path}: no such library file")
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"{path}: not a readable viseme library JSON ({exc})") from None
        return VisemeLibrary.from_dict(doc), []
    from visemecap.toolkit.analysis_file import AnalysisFile

    with AnalysisFile.open(path, "r") as a:
        doc = a.read_library()
        if doc is None:
            raise InputError(
                f"{path}: the analysis file has no viseme library; run "
                f"'toolkit extract {path}' first"
            )
        curves = [c for c in a.iter_takes() if c.kind == "vcv"]
    return VisemeLibrary.from_dict(doc), curves


def library_request(args):
    """Targets, experiment and defaults for ``--library``: a thin adapter over the viseme
    library and target rules of the extraction stage
    (``toolkit.extraction.targets.targets_for_sequence``).

    Timing: the protocol's instants (``toolkit.extraction.labelling.expected_instants``) on
    beats every 60/speed s; the curve rests at the library's static NEUTRAL pose (the first/last
    centre if the library has none) from at least ``REST_S`` before the first viseme and from
    max(one beat, ``REST_S``) after the last: going to and from rest does not speed up with
    the tempo (with one beat at 200 spm the end was often infeasible)."""
    from visemecap.corpus import load_corpus, parse_viseme_notation
    from visemecap.toolkit.extraction.labelling import beats_needed, expected_instants
    from visemecap.toolkit.extraction.targets import targets_for_sequence
    from visemecap.toolkit.synthesis.gamma import gamma_from_curves

    if args.speed <= 0:
        raise InputError(f"--speed must be positive (syllables per minute), got {args.speed}")
    corpus = load_corpus()
    experiment = corpus.experiment(args.experiment)
    library, curves = load_library(args.library)
    seq = parse_viseme_notation(args.word, corpus)
    seq_targets = targets_for_sequence(
        seq,
        library,
        experiment.viseme_type,
        experiment.range_type,
        args.speed,
        enhanced=experiment.enhanced,
        corpus=corpus,
    )
    period = 60.0 / args.speed
    kind = "vcv" if seq_targets.context == "vcv" else "word"
    beats = period * np.arange(beats_needed(kind, seq, corpus) + 2)
    instants = expected_instants(kind, seq, beats, period, float(beats[-1]), corpus)
    instants = instants + max(0.0, REST_S - float(instants[0]))
    targets = seq_targets.to_targets(
        instants, start_s=0.0, end_s=float(instants[-1] + max(period, REST_S))
    )
    try:
        rest = np.asarray(library.cell("type0", "NEUTRAL").centre, float)
    except InputError:
        rest = None
    gamma = parse_gamma(args.gamma, None) if args.gamma is not None else None
    if args.gamma is None and experiment.interpolation == "constraints":
        same_speed = [c for c in curves if abs(float(c.speed_spm) - args.speed) < 1e-9]
        gamma = gamma_from_curves(same_speed) if same_speed else "auto"
    return targets, experiment, gamma, rest


def write_csv(result, path: Path, fps: float, pc_names, force: bool = False):
    t0, t1 = result.domain_s
    t = np.arange(t0, t1 + 0.5 / fps, 1.0 / fps)
    values = result.evaluate(t)
    head = ["time_s"] + list(pc_names)
    cols = [t[:, None], values]
    if values.shape[1] == 1:
        head += ["velocity", "acceleration"]
        cols += [result.evaluate(t, 1), result.evaluate(t, 2)]
    data = np.hstack(cols)
    with output_file(path, force=force) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        w.writerows([[f"{v:.9g}" for v in row] for row in data])


def write_plot(result, path: Path, pc_names, title: str, force: bool = False):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tg = result.targets
    t = np.linspace(*result.domain_s, 1000)
    values = result.evaluate(t)
    n = values.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.6 * n + 0.6), sharex=True, squeeze=False)
    for k, ax in enumerate(axes[:, 0]):
        ax.plot(t, values[:, k], color="C0", label="synthesised")
        err = np.vstack((tg.centre[:, k] - tg.lower[:, k], tg.upper[:, k] - tg.centre[:, k]))
        ax.errorbar(
            tg.times_s,
            tg.centre[:, k],
            yerr=np.maximum(err, 0),
            fmt="o",
            color="C3",
            capsize=4,
            label="target centre and range",
        )
        if tg.labels:
            for x, y, s in zip(tg.times_s, tg.upper[:, k], tg.labels):
                ax.annotate(s, (x, y), textcoords="offset points", xytext=(0, 4), ha="center")
        ax.set_ylabel(pc_names[k])
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize="small")
    axes[0, 0].set_title(title, fontsize="small")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    with output_file(path, force=force) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


def check_usage(args) -> None:
    """UsageError (exit 2) for options that do not fit together or values that cannot be."""
    if (args.targets is None) == (args.library is None):
        raise UsageError("give exactly one of --targets CSV or --library FILE")
    if args.library is not None:
        for name in ("word", "experiment", "speed"):
            if getattr(args, name) is None:
                raise UsageError(f"--library needs --{name}")
    if not (math.isfinite(args.fps) and 0 < args.fps <= 100_000):
        raise UsageError(f"--fps must be a sampling rate from above 0 to 100000 Hz, got {args.fps}")
    if not math.isfinite(args.mu) or args.mu < 0:
        raise UsageError(f"--mu must be a finite number >= 0, got {args.mu}")
    if sum(is_stdout(p) for p in (args.out, args.csv, args.plot)) > 1:
        raise UsageError("only one of --out, --csv and --plot can be '-' (standard output)")


def run(args) -> int:
    from visemecap.toolkit.synthesis import (
        SynthesisConfig,
        config_for_experiment,
        spline_baseline,
        synthesize,
    )

    check_usage(args)
    outputs = {"--out": args.out, "--csv": args.csv, "--plot": args.plot}
    outputs.update(synth_exports.outputs(args))
    check_outputs(outputs, (args.targets, args.library), force=args.force)
    if args.plot is not None and not is_stdout(args.plot) and args.plot.suffix.lower() != ".png":
        raise UsageError(f"--plot {args.plot}: the plot is a PNG image; name it *.png (or '-')")
    experiment = None
    if args.targets is not None:
        targets = read_targets_csv(args.targets)
        gamma = parse_gamma(args.gamma, None)
        pc_names = ["value"]
        config = SynthesisConfig(
            boundary=not args.no_boundary,
            ranges=not args.no_ranges,
            local_accel=False,
            global_accel=gamma is not None,
            zero_accel=not args.no_zero_accel,
            gamma=gamma,
            mu=args.mu,
            start_value=args.start_value,
            end_value=args.end_value,
            knots_per_gap=args.knots_per_gap,
        )
    else:
        targets, experiment, gamma, rest = library_request(args)
        pc_names = [f"pc{k + 1}" for k in range(targets.n_pcs)]
        start = rest if args.start_value is None else args.start_value
        end = rest if args.end_value is None else args.end_value
        config = config_for_experiment(experiment, gamma, args.mu, start, end, args.knots_per_gap)
        if experiment.interpolation == "constraints":
            config = config.with_(
                boundary=not args.no_boundary,
                ranges=config.ranges and not args.no_ranges,
                zero_accel=not args.no_zero_accel,
            )
    synth_exports.check(args, targets)
    if experiment is not None and experiment.interpolation == "spline":
        result = spline_baseline(targets, config)
        gamma = None
    else:
        result = synthesize(targets, config, solver=args.solver)
    doc = result.to_dict()
    doc["pcs"] = list(pc_names)
    doc["software_version"] = __version__
    if experiment is not None:
        doc["request"] = {
            "library": str(args.library),
            "word": args.word,
            "experiment": experiment.number,
            "speed_spm": args.speed,
            "experiment_label": experiment.label,
        }
    if args.out:
        with output_file(args.out, force=args.force) as tmp:
            tmp.write_text(json.dumps(doc, indent=1))
    if args.csv:
        write_csv(result, args.csv, args.fps, pc_names, args.force)
    if args.plot:
        g = "none" if gamma is None else ", ".join(f"{v:.4g}" for v in result.gamma)
        write_plot(
            result,
            args.plot,
            pc_names,
            f"gamma={g}, mu={result.mu:g}, {result.solver}: {result.status}",
            args.force,
        )
    synth_exports.write(
        args, result, lambda path: output_file(path, force=args.force, suffix=Path(path).suffix)
    )
    gtxt = "off" if gamma is None else ", ".join(f"{v:.6g}" for v in result.gamma)
    to_stdout = any(is_stdout(p) for p in (args.out, args.csv, args.plot))
    print(
        f"synthesised {targets.n_targets} targets over {result.domain_s[0]:.3f}-"
        f"{result.domain_s[1]:.3f} s: status {result.status}, objective "
        f"{', '.join(f'{v:.6g}' for v in result.objective)}, gamma {gtxt}, mu {result.mu:g}",
        file=sys.stderr if to_stdout else sys.stdout,
    )
    return 0 if result.ok else 1

"""``toolkit synth``: synthesise a trajectory with the constraint-based coarticulation model.

Two sources of targets:

* ``--targets targets.csv`` (explicit key poses, one PC): columns ``time_s,centre,min,max`` and
  optionally ``a`` (over/under-articulation in [-1, 1]) and ``label``. The curve starts and ends
  at rest at the first and last centre unless ``--start-value`` / ``--end-value`` say otherwise.
* ``--library FILE --word W --experiment N --speed S``: targets from a viseme library built by
  ``toolkit extract`` (issue 5) with the target rules of the paper, for a Table 4 experiment.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from visemecap import __version__
from visemecap.errors import InputError

REQUIRED = ("time_s", "centre", "min", "max")


def register(sub):
    p = sub.add_parser(
        "synth", help="synthesise a viseme trajectory (constraint-based coarticulation QP)",
        description="Synthesise a smooth trajectory through viseme targets with the paper's "
                    "constraint-based coarticulation model, solved exactly as a QP. Exit codes: "
                    "0 ok, 3 bad input (e.g. a malformed CSV), 4 infeasible constraints (the "
                    "message names the conflicting constraint groups and targets).")
    src = p.add_argument_group("targets (one of)")
    src.add_argument("--targets", type=Path, metavar="CSV",
                     help="explicit targets: columns time_s,centre,min,max[,a][,label]; one PC")
    src.add_argument("--library", type=Path, metavar="FILE",
                     help="analysis file holding the viseme library (needs --word, "
                          "--experiment, --speed)")
    src.add_argument("--word", help="word in viseme notation, e.g. JiBeKiRoNa (with --library)")
    src.add_argument("--experiment", type=int, help="Table 4 experiment number 0-15 (with --library)")
    src.add_argument("--speed", type=int, help="speaking rate, syllables per minute (with --library)")
    out = p.add_argument_group("output")
    out.add_argument("--out", type=Path, metavar="JSON",
                     help="curve file: degree, knots, control points per PC, targets, bounds, "
                          "gamma, mu, constraints and solver status")
    out.add_argument("--csv", type=Path, help="the curve sampled at --fps: time_s and one column "
                                              "per PC (plus velocity and acceleration for one PC)")
    out.add_argument("--fps", type=float, default=300.0, help="sampling rate of --csv (default 300)")
    out.add_argument("--plot", type=Path, metavar="PNG", help="plot of the curve, targets and ranges")
    m = p.add_argument_group("model")
    m.add_argument("--gamma", default=None, metavar="VALUE|auto|none",
                   help="global acceleration limit (units/s²); 'auto' = smallest feasible; "
                        "'none' = no global limit (default for --targets)")
    m.add_argument("--mu", type=float, default=1e-6, help="smoothness weight (default 1e-6)")
    m.add_argument("--start-value", type=float, help="value at the start (default: first centre)")
    m.add_argument("--end-value", type=float, help="value at the end (default: last centre)")
    m.add_argument("--no-boundary", action="store_true", help="drop the boundary constraints (Table 1)")
    m.add_argument("--no-ranges", action="store_true", help="drop the range constraints (Eq. 2.4)")
    m.add_argument("--no-zero-accel", action="store_true",
                   help="drop zero acceleration at targets (Eq. 2.7)")
    m.add_argument("--knots-per-gap", type=int, default=2, help="knots between targets (default 2)")
    m.add_argument("--solver", default="daqp", choices=("daqp", "slsqp", "paper"),
                   help="daqp (exact, default) or a reference: slsqp, paper (Eq. 2.8-2.10)")
    p.set_defaults(func=run)


def read_targets_csv(path: Path):
    """Targets (one PC) from a CSV; InputError naming the line and column on bad content."""
    from toolkit.synthesis import Targets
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
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}; expected a header "
                         f"line 'time_s,centre,min,max' (optional: a, label), got {header or 'nothing'}")
    cols = {c: [] for c in REQUIRED + ("a",)}
    labels = []
    for line, row in enumerate(reader, start=2):
        row = {(k or "").strip(): (v or "").strip() for k, v in row.items()}
        for c in REQUIRED + (("a",) if "a" in header else ()):
            try:
                value = float(row[c]) if row[c] != "" or c != "a" else 0.0
            except ValueError:
                raise InputError(f"{path}, line {line}: column '{c}' is {row[c]!r}, "
                                 "not a number") from None
            if not math.isfinite(value):
                raise InputError(f"{path}, line {line}: column '{c}' is not finite")
            cols[c].append(value)
        labels.append(row.get("label", ""))
    if not cols["time_s"]:
        raise InputError(f"{path}: no targets (the file has a header but no rows)")
    a = cols["a"] if "a" in header else None
    return Targets(np.array(cols["time_s"]), np.array(cols["centre"]), np.array(cols["min"]),
                   np.array(cols["max"]), a=None if a is None else np.array(a),
                   labels=tuple(labels) if any(labels) else None)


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


def _library_targets(args):
    """Targets from the viseme library (issue 5): a thin adapter over toolkit.extraction."""
    for name in ("word", "experiment", "speed"):
        if getattr(args, name) is None:
            raise InputError(f"--library needs --{name}")
    try:
        from toolkit.extraction.targets import targets_for_sequence  # noqa: F401
    except ImportError:
        raise InputError("toolkit synth --library needs the viseme library and target rules "
                         "of issue 5 (toolkit.extraction), which are not available in this "
                         "version; use --targets targets.csv for explicit targets") from None
    raise InputError("toolkit synth --library is not wired to toolkit.extraction yet")


def write_csv(result, path: Path, fps: float, pc_names):
    t0, t1 = result.domain_s
    t = np.arange(t0, t1 + 0.5 / fps, 1.0 / fps)
    values = result.evaluate(t)
    head = ["time_s"] + list(pc_names)
    cols = [t[:, None], values]
    if values.shape[1] == 1:
        head += ["velocity", "acceleration"]
        cols += [result.evaluate(t, 1), result.evaluate(t, 2)]
    data = np.hstack(cols)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        w.writerows([[f"{v:.9g}" for v in row] for row in data])


def write_plot(result, path: Path, pc_names, title: str):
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
        ax.errorbar(tg.times_s, tg.centre[:, k], yerr=np.maximum(err, 0), fmt="o", color="C3",
                    capsize=4, label="target centre and range")
        if tg.labels:
            for x, y, s in zip(tg.times_s, tg.upper[:, k], tg.labels):
                ax.annotate(s, (x, y), textcoords="offset points", xytext=(0, 4), ha="center")
        ax.set_ylabel(pc_names[k])
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize="small")
    axes[0, 0].set_title(title, fontsize="small")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args) -> int:
    from toolkit.synthesis import SynthesisConfig, synthesize
    if (args.targets is None) == (args.library is None):
        raise InputError("give exactly one of --targets CSV or --library FILE")
    if args.targets is not None:
        targets = read_targets_csv(args.targets)
        gamma = parse_gamma(args.gamma, None)
        pc_names = ["value"]
    else:
        targets, gamma, pc_names = _library_targets(args)
    config = SynthesisConfig(
        boundary=not args.no_boundary, ranges=not args.no_ranges, local_accel=False,
        global_accel=gamma is not None, zero_accel=not args.no_zero_accel, gamma=gamma,
        mu=args.mu, start_value=args.start_value, end_value=args.end_value,
        knots_per_gap=args.knots_per_gap)
    result = synthesize(targets, config, solver=args.solver)
    doc = result.to_dict()
    doc["pcs"] = list(pc_names)
    doc["software_version"] = __version__
    if args.out:
        args.out.write_text(json.dumps(doc, indent=1))
    if args.csv:
        write_csv(result, args.csv, args.fps, pc_names)
    if args.plot:
        g = "none" if gamma is None else ", ".join(f"{v:.4g}" for v in result.gamma)
        write_plot(result, args.plot, pc_names,
                   f"gamma={g}, mu={result.mu:g}, {args.solver}: {result.status}")
    gtxt = "off" if gamma is None else ", ".join(f"{v:.6g}" for v in result.gamma)
    print(f"synthesised {targets.n_targets} targets over {result.domain_s[0]:.3f}-"
          f"{result.domain_s[1]:.3f} s: status {result.status}, objective "
          f"{', '.join(f'{v:.6g}' for v in result.objective)}, gamma {gtxt}, mu {result.mu:g}")
    return 0 if result.ok else 1

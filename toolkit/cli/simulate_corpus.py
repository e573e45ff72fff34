"""``toolkit simulate-corpus``: the paper's corpus spoken by a synthetic speaker, written as a
raw session file (takes, beats, prompts) and an analysis file (measured PC curves, truth).

The simulators are imported inside the command; the files are written by
:mod:`toolkit.simulated_session`."""

from __future__ import annotations

import math
from pathlib import Path

from visemecap.errors import InputError, UsageError
from visemecap.outputs import make_output_folder
from visemecap.progress import add_quiet_option, progress

MAX_NOISE_MM = 10.0  # far above any marker system's noise: a larger value is a typo
MAX_REPS = 100
MAX_SPEED_SPM = 600


def register(sub) -> None:
    # the simulators are imported by this command only (the toolkit's modules never import them)
    from visemecap.simulators.corpus import PLAN_KINDS
    from visemecap.simulators.generators import GENERATORS
    from visemecap.simulators.speaker import PRESETS

    p = sub.add_parser(
        "simulate-corpus",
        description="Simulate the paper's recording protocol with a synthetic speaker: the static "
        "visemes (each held once), the VCV corpus (9 consonants x 16 vowel pairs x "
        "reps) and the Table 6 words (reps each). Writes DIR/<speaker>-<speed>spm.h5 "
        "(raw session: takes, beats, prompts) and DIR/<speaker>-<speed>spm.analysis.h5 "
        "(PC curves with measurement noise, marked simulated, plus the ground truth: "
        "noise-free curves and label instants with source=truth, for checking only).",
    )
    p.add_argument("--speaker", choices=sorted(PRESETS), default="female")
    p.add_argument("--speed", type=int, default=100, help="syllables per minute (100 or 200)")
    p.add_argument("--out", required=True, type=Path, help="output folder (created)")
    p.add_argument("--reps", type=int, default=None, help="repetitions per item (default 10)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--items",
        default=None,
        help="narrow the VCV items: a count (first N) or names, e.g. aNa,eBi",
    )
    p.add_argument(
        "--plan",
        default=",".join(PLAN_KINDS),
        help=f"parts to record, comma-separated from {','.join(PLAN_KINDS)} (default all)",
    )
    p.add_argument(
        "--noise",
        type=float,
        default=0.03,
        help=f"measurement noise added to every PC, 0 to {MAX_NOISE_MM:g} mm (default 0.03)",
    )
    p.add_argument(
        "--generator",
        choices=GENERATORS,
        default="task-dynamics",
        help="the speaker's mechanism (docs/speaker-model.md): task-dynamics (default; pliancy "
        "springs and damped articulators), constraint (the paper's QP from a known library), "
        "dominance (Cohen-Massaro blend), null-context (one target per viseme whatever its "
        "neighbours), position-only (targets depend on the position, not the neighbours)",
    )
    add_quiet_option(p)
    p.set_defaults(func=run)


def check_usage(args) -> None:
    """UsageError (exit 2) for numbers the simulation cannot run with."""
    if not (math.isfinite(args.noise) and 0 <= args.noise <= MAX_NOISE_MM):
        raise UsageError(f"--noise {args.noise:g}: expected 0 to {MAX_NOISE_MM:g} mm")
    if args.reps is not None and not 1 <= args.reps <= MAX_REPS:
        raise UsageError(f"--reps {args.reps}: expected 1 to {MAX_REPS}")
    if not 1 <= args.speed <= MAX_SPEED_SPM:
        raise UsageError(f"--speed {args.speed}: expected 1 to {MAX_SPEED_SPM} syllables per min")


def run(args) -> int:
    from visemecap.simulators.corpus import simulate_session
    from visemecap.toolkit.simulated_session import session_paths, write_session

    check_usage(args)
    make_output_folder(args.out)
    for path in session_paths(args.out, args.speaker, args.speed):
        if path.exists():
            raise InputError(
                f"{path} exists; simulated sessions are never overwritten: choose another "
                f"--out folder or remove the old files"
            )
    plan = tuple(s.strip() for s in args.plan.split(",") if s.strip())
    bar = progress(total=1, desc="simulating", unit="take", leave=False, quiet=args.quiet)

    def report(done, total):
        bar.total = total
        bar.n = done
        bar.refresh()

    session = simulate_session(
        args.speaker,
        args.speed,
        seed=args.seed,
        reps=args.reps,
        items=args.items,
        plan=plan,
        noise_mm=args.noise,
        progress=report,
        generator=args.generator,
    )
    bar.close()
    raw, analysis = write_session(session, args.out)
    n = len(session.takes)
    print(f"simulated {n} takes ({args.speaker}, {args.speed} spm, {args.generator} speaker)")
    print(f"raw session:   {raw}")
    print(f"analysis file: {analysis}")
    return 0

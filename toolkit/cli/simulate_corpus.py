"""``toolkit simulate-corpus``: the paper's corpus spoken by a synthetic speaker, written as a
raw session file (takes, beats, prompts) and an analysis file (measured PC curves, truth)."""

from __future__ import annotations

import sys
from pathlib import Path

from tqdm import tqdm

from visemecap import __version__
from visemecap.errors import InputError
from visemecap.simulators.corpus import PLAN_KINDS, SESSION_START_NS, simulate_session
from visemecap.simulators.generators import GENERATORS
from visemecap.simulators.speaker import PRESETS


def register(sub) -> None:
    p = sub.add_parser(
        "simulate-corpus",
        help="simulate one speaker's corpus at one speed",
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
        help="measurement noise added to every PC, mm (default 0.03)",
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
    p.set_defaults(func=run)


def run(args) -> int:
    plan = tuple(s.strip() for s in args.plan.split(",") if s.strip())
    bar = tqdm(total=1, desc="simulating", unit="take", file=sys.stderr, leave=False)

    def progress(done, total):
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
        progress=progress,
        generator=args.generator,
    )
    bar.close()
    raw, analysis = write_session(session, args.out)
    n = len(session.takes)
    print(f"simulated {n} takes ({args.speaker}, {args.speed} spm, {args.generator} speaker)")
    print(f"raw session:   {raw}")
    print(f"analysis file: {analysis}")
    return 0


def session_paths(out: Path, speaker: str, speed_spm: int) -> tuple[Path, Path]:
    stem = f"{speaker}-{speed_spm}spm"
    return out / f"{stem}.h5", out / f"{stem}.analysis.h5"


def write_session(session, out: Path) -> tuple[Path, Path]:
    """Write a :class:`simulators.corpus.SimulatedSession` as a raw session file and an
    analysis file in ``out``; returns their paths. Refuses to overwrite either."""
    import numpy as np

    from visemecap.rig.session_file import RawSessionWriter, SessionMetadata, TakeStart
    from visemecap.toolkit.analysis_file import (
        AnalysisFile,
        AnalysisMetadata,
        Labels,
        TakeCurves,
        TruthCurves,
    )

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    raw_path, ana_path = session_paths(out, session.speaker, session.speed_spm)
    for path in (raw_path, ana_path):
        if path.exists():
            raise InputError(
                f"{path} exists; raw sessions are never overwritten: choose another "
                f"--out folder or remove the old files"
            )
    session_id = f"sim-{session.speaker}-{session.speed_spm}-seed{session.seed}"
    config = (
        f"# simulated session\nspeaker = \"{session.speaker}\"\n"
        f"speed_spm = {session.speed_spm}\nseed = {session.seed}\n"
        f"noise_mm = {session.noise_mm}\nfps = {session.fps}\n"
        f"generator = \"{session.generator}\"\n"
    )
    meta = SessionMetadata(
        session_id=session_id,
        speaker=session.speaker,
        speed_spm=session.speed_spm,
        rig_config_toml=config,
        software_version=__version__,
        simulated=True,
    )
    wrapped, unwrapped = session.beat_device_us()
    beat_ns = session.beat_host_ns()
    with RawSessionWriter.create(raw_path, meta) as w:
        w.append_beats(np.arange(len(beat_ns)), wrapped, unwrapped, beat_ns)
        for take in session.takes:
            start_ns = SESSION_START_NS + int(round(take.start_s * 1e9))
            end_ns = SESSION_START_NS + int(round(take.end_s * 1e9))
            w.begin_take(
                TakeStart(
                    take.take_id,
                    take.prompt,
                    take.item,
                    take.repetition,
                    take.speed_spm,
                    take.kind,
                    take.sequence,
                    start_ns,
                )
            )
            w.end_take(take.take_id, "complete", end_ns)

    ameta = AnalysisMetadata(
        raw_session_path=str(raw_path.name),
        raw_session_id=session_id,
        speaker=session.speaker,
        speed_spm=session.speed_spm,
        simulated=True,
        face_model="visemecap-default-1",
        software_version=__version__,
    )
    with AnalysisFile.create(ana_path, ameta) as a:
        for take in session.takes:
            u = take.utterance
            a.write_take(
                TakeCurves(
                    take.take_id,
                    take.item,
                    take.kind,
                    take.repetition,
                    take.speed_spm,
                    take.sequence,
                    u.times_s,
                    take.measured_pcs,
                    None,
                    None,
                    {"simulated": True},
                    start_ns=SESSION_START_NS + int(round(take.start_s * 1e9)),
                )
            )
            a.write_truth(take.take_id, TruthCurves(u.times_s, u.pcs, u.targets_pc))
            # Truth confidence 1 = visibly produced (a speed minimum in the curve), 0 = the
            # curve passes through without one and the instant is only the scheduled one.
            a.write_labels(
                take.take_id,
                Labels(list(take.sequence), u.instants_s, "truth", u.visible.astype(float)),
            )
    return raw_path, ana_path

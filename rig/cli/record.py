"""``rig record``: run a session plan on the rig and write the raw session file."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser(
        "record",
        help="record a session: prompts, beats, cameras -> raw session file",
        description="Run a corpus plan on the rig: for each take show the prompt and a beat "
        "count-in, record from a beat to a beat, store the take. After each take: "
        "Enter = next, r = redo (the earlier take is kept, marked superseded), "
        "s = skip next, p = pause, q = quit. If --out exists the session is resumed "
        "and only what is missing is recorded. SIGINT/SIGTERM abort the current "
        "take, flush and exit 0. Live status goes to stderr, prompts to stdout.",
    )
    p.add_argument(
        "--config", required=True, help="rig config TOML, or a shipped name: sim, example-v4l2"
    )
    p.add_argument(
        "--out", required=True, type=Path, help="raw session file (.h5) to create or resume"
    )
    p.add_argument("--speaker", default="anonymous", help="speaker name stored in the session")
    p.add_argument(
        "--speed",
        type=int,
        default=None,
        help="syllables per minute = metronome tempo, 30-600 (default 100; a resumed "
        "session keeps its own)",
    )
    p.add_argument(
        "--plan",
        choices=("vcv", "static", "words", "all"),
        default="vcv",
        help="what to record (default vcv: the 144 VCV items x repetitions)",
    )
    p.add_argument(
        "--reps", type=int, default=None, help="repetitions per item (default: corpus, 10 for VCV)"
    )
    p.add_argument("--items", type=int, default=None, help="only the first N items of each kind")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds even if the plan is unfinished",
    )
    p.add_argument(
        "--metronome",
        default=None,
        metavar="PORT",
        help="metronome serial port or pyserial URL (overrides the config; 'sim' = virtual)",
    )
    p.add_argument(
        "--camera",
        action="append",
        default=None,
        metavar="URI",
        help="camera URI (twice for two cameras; overrides the config's in order)",
    )
    p.add_argument(
        "--no-prompt",
        action="store_true",
        help="run the plan on the beats without waiting for an operator",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from visemecap.errors import InputError
    from visemecap.rig.config import load_rig_config
    from visemecap.rig.daemon import Daemon, RecordOptions

    if args.speed is not None and not 30 <= args.speed <= 600:
        raise InputError(f"--speed {args.speed}: the metronome supports 30-600 spm")
    if args.duration is not None and args.duration <= 0:
        raise InputError(f"--duration {args.duration}: must be positive seconds")
    cfg = load_rig_config(args.config).with_overrides(args.metronome, args.camera)
    cfg.require_cameras()
    opts = RecordOptions(
        out=args.out,
        speaker=args.speaker,
        speed_spm=args.speed,
        plan=args.plan,
        reps=args.reps,
        items=args.items,
        duration_s=args.duration,
        no_prompt=args.no_prompt,
    )
    return Daemon(cfg, opts).run()

"""``rig record``: run a session plan on the rig and write the raw session file."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser(
        "record",
        description="Run a corpus plan on the rig: for each take show the prompt and a beat "
        "count-in, record from a beat to a beat, store the take. After each take: "
        "Enter = next, r = redo (the earlier take is kept, marked superseded), "
        "s = skip next, p = pause, q = quit. If --out exists the session is resumed "
        "and only what is missing is recorded. SIGINT/SIGTERM abort the current "
        "take, flush and exit 0. Live status goes to stderr, prompts to stdout. "
        "A browser console (live camera views, beats, prompts, the same controls) is served "
        "on 127.0.0.1:8765 unless --no-console; its URL, with this session's control "
        "token, is printed at the start (docs/console.md).",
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
        "--layout",
        type=Path,
        default=None,
        metavar="DIR",
        help="marker layouts made by rig layout: each camera tracks with DIR/<name>.layout.toml "
        "(overrides the config's layout keys)",
    )
    p.add_argument(
        "--no-prompt",
        action="store_true",
        help="run the plan on the beats without waiting for an operator",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="resume a session with other cameras (names, sources, triggers) than it was "
        "recorded with; the change is stored with the session (docs/raw-session-format.md)",
    )
    p.add_argument(
        "--console",
        default="127.0.0.1:8765",
        metavar="HOST:PORT",
        help="where the browser console listens (default 127.0.0.1:8765; another free port "
        "if that one is taken; port 0 = any free port)",
    )
    p.add_argument("--no-console", action="store_true", help="serve no browser console")
    p.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="no periodic status line and no informational log lines on stderr (warnings, "
        "errors and the prompts still show)",
    )
    p.add_argument(
        "--console-bind",
        action="store_true",
        help="allow --console on an address other than the loopback (anyone who reaches it "
        "sees the cameras; controls still need the token)",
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
    cfg = load_rig_config(args.config).with_overrides(args.metronome, args.camera, args.layout)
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
        force=args.force,
        quiet=args.quiet,
    )
    if args.no_console:
        return Daemon(cfg, opts).run()
    return _run_with_console(cfg, opts, args.console, args.console_bind)


def _run_with_console(cfg, opts, address: str, allow_remote: bool) -> int:
    import sys

    from visemecap.rig.console.binding import ConsoleAddress, is_loopback
    from visemecap.rig.console.feed import ConsoleFeed
    from visemecap.rig.console.server import ConsoleServer
    from visemecap.rig.daemon import Daemon

    where = ConsoleAddress.parse(address, allow_remote=allow_remote)
    feed = ConsoleFeed()
    with ConsoleServer(feed, where) as server:
        if not is_loopback(where.host):
            print(
                f"rig record: WARNING: the console listens on {where.host}:{server.port}, "
                "reachable from other machines: anyone who reaches it sees the cameras "
                "(controls need the token)",
                file=sys.stderr,
                flush=True,
            )
        print(
            f"console: {server.url}  (prompter: {server.prompter_url})",
            file=sys.stderr,
            flush=True,
        )
        return Daemon(cfg, opts, console=feed).run()

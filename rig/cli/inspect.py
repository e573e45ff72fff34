"""``rig inspect FILE``: a summary of a raw session file.

``--verify`` checks every checksum the rig stored (``/digests``: each take's rows, the
session-level data, finished video files) and prints per take ok / damaged (naming the
dataset and rows) / unverified (no checksum: a take cut off by a crash, or a file from before
checksums); exit 3 when anything is damaged, else 0.

Exits 3 (InputError) with a clear message on a missing, truncated, corrupt or foreign file,
and at once (no waiting) on a session a live rig is still writing. An analysis file is the
toolkit's format: ``toolkit inspect`` summarises it. ``rig inspect ANALYSIS`` still works for
one release (a deprecation notice, then the toolkit's summary, from a separate process so that
the rig never imports the toolkit).
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict

from visemecap.errors import InputError
from visemecap.file_kinds import ANALYSIS_FORMAT, file_format
from visemecap.rig.session_file import RawSession
from visemecap.rig.session_file.reader import refuse_if_recording, with_repair_hint
from visemecap.rig.session_summary import raw_summary, summarise_raw


def register(sub) -> None:
    p = sub.add_parser(
        "inspect",
        description="Print a summary of a visemecap raw session file (takes by status, "
        "durations, frames per camera, drops, beats, events). Exits 3 with a message when the "
        "file is missing, truncated, corrupt, not a visemecap file, or still being written by a "
        "running rig. Analysis files are summarised by `toolkit inspect`. With --verify: "
        "check every stored checksum and list each take as ok, damaged (exit 3) or unverified.",
    )
    p.add_argument("file", help="raw session (.h5)")
    p.add_argument("--takes", action="store_true", help="also list every take, one per line")
    p.add_argument(
        "--json", action="store_true", help="print the summary as one JSON object instead"
    )
    p.add_argument(
        "--verify",
        action="store_true",
        help="check every stored checksum instead of summarising: per take ok / damaged / "
        "unverified; exit 3 when anything is damaged",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    refuse_if_recording(args.file)
    try:
        fmt = file_format(args.file)
    except InputError as exc:
        raise with_repair_hint(exc, args.file) from None
    if fmt == ANALYSIS_FORMAT and args.verify:
        raise InputError(
            f"{args.file}: an analysis file; --verify checks the checksums of raw session "
            "files (analysis files are rewritten whole and carry none)"
        )
    if fmt == ANALYSIS_FORMAT:
        print(
            f"rig: 'rig inspect' of an analysis file is deprecated and goes in the next release; "
            f"use 'toolkit inspect {args.file}'",
            file=sys.stderr,
        )
        cmd = [sys.executable, "-m", "visemecap.toolkit.cli", "inspect", args.file]
        cmd += ["--takes"] * args.takes + ["--json"] * args.json
        done = subprocess.run(cmd, capture_output=True, text=True)
        print(done.stdout, end="")
        print(done.stderr, end="", file=sys.stderr)
        return done.returncode
    if args.verify:
        return verify(args)
    with RawSession.open(args.file, verify=False) as s:
        if args.json:
            print(json.dumps(raw_summary(s, list_takes=args.takes), indent=1))
        else:
            print(summarise_raw(s, list_takes=args.takes))
    return 0


def verify(args) -> int:
    with RawSession.open(args.file, verify=False) as s:
        report = s.verify_all()
    if args.json:
        print(
            json.dumps(
                {
                    "has_checksums": report.has_table,
                    "damaged": report.any_damaged,
                    "session": asdict(report.session),
                    "takes": [asdict(t) for t in report.takes],
                },
                indent=1,
            )
        )
    else:
        print("\n".join(report.lines()))
    if report.any_damaged:
        print(
            f"rig: {args.file}: damaged data (listed above); `rig repair {args.file} --out "
            "COPY.h5` writes a copy without the damaged takes",
            file=sys.stderr,
        )
        return 3
    return 0

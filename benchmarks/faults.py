"""Fault-injection counts: faults tried, survived, data lost, tracebacks (goal: 0 lost, 0
tracebacks), over the cases tests/faults covers:

- a full disk (RLIMIT_FSIZE) at several points of a session, 2-slot and default capture ring,
  and a ring above the limit: survived = documented exit code, every take logged saved is
  complete with its beats and frames (after `rig repair` if the file needs it), the original
  unchanged by the repair;
- a second `rig record` of a live session with HDF5 file locking off: survived = exit 3 naming
  the first recorder's pid and all the first one's takes complete;
- outputs pointed at an input, an existing file, a symlink: survived = exit 3, nothing changed;
- damaged HDF5 metadata (tests/faults/metadata_fuzz.py: every attribute, dataset and group of a
  raw session and an analysis file removed, retyped, reshaped, truncated, stripped of a field;
  inspect, export and labels run on each): survived = exit 0 or 3 with a message, no
  traceback, no Python class name;
- bad arguments and inputs of the command line (synth --fps 0, --plot x.csv, calibration
  report --png x.h5, rig view of a session without cameras, rig check --seconds -1, board into
  a missing folder, simulate-corpus --noise -1/nan and --out onto a file, a crafted take id,
  ...): survived = the documented exit code (2 usage, 3 bad input), no traceback;
- `rig record` killed with SIGKILL: survived = its capture workers exit without a traceback;
- beats (tests/faults/beat_faults.py): three well-framed `BEAT n t` lines with wrong numbers
  injected into a take, with a CRC16 device and a plain XOR8 one, and 5 % dropped plus 5 %
  corrupted lines (three seeds): survived = exit 0, every item complete, every complete take
  lasting its 4 device beats with frames and its stored gaps matching its beats, the forged
  lines all rejected and counted; data lost = takes that are not so;
- bit rot (tests/faults/bitrot.py): a recorded session with raw images and video verified
  clean, then one byte flipped (in a copy) in a finished take's 2D rows, raw images, beats
  and video file: survived = `rig inspect --verify` exits 3 naming the dataset and take and
  the reader of those rows (`rig export`, `rig view`, `toolkit retrack`) exits 3; data lost =
  a damaged take read as good (exit 0); plus SIGKILL mid-take: every finished take verified,
  the interrupted one unverified;
- line-check noise: 300,000 beat lines with every body bit flipped at 1 % and at 5 %, judged by
  each check and then by the beat numbering: data lost = damaged lines accepted as a beat
  with a wrong number or time (printed per check beside the formula).

    .venv/bin/python benchmarks/faults.py [PART ...]

PART: full-disk, second-recorder, outputs, metadata, command-line, killed-rig, beats, bitrot,
noise (default all).
"""

from __future__ import annotations

import hashlib
import os
import re
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.faults.rig_runs import file_size_limit, record, rig, write_config  # noqa: E402
from visemecap.errors import InputError  # noqa: E402
from visemecap.rig.session_file import RawSession  # noqa: E402

FULL_DISK = [(2, 2, 2e6), (2, 2, 5e6), (2, 2, 8.5e6), (None, 1, 14e6), (None, 1, 19e6)]
CSV = "time_s,centre,min,max\n0.0,0,-0.1,0.1\n0.2,1.5,1.2,1.8\n0.4,0,-0.1,0.1\n"


class Tally:
    def __init__(self):
        self.tried = self.survived = self.lost = self.tracebacks = 0

    def add(self, survived: bool, lost: int, tracebacks: int, what: str) -> None:
        self.tried += 1
        self.survived += survived and not lost and not tracebacks
        self.lost += lost
        self.tracebacks += tracebacks
        if not survived or lost or tracebacks:
            print(f"# failed: {what} (lost {lost}, tracebacks {tracebacks})", flush=True)


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _lost(path: Path, saved: list[str]) -> int:
    """Saved takes not complete with their beats and frames in ``path``."""
    try:
        with RawSession.open(path) as s:
            status = {t.take_id: t.status for t in s.takes}
            return sum(
                status.get(t) != "complete"
                or len(s.take_beats(t)) != 4
                or len(s.take_frames(t, "left")) == 0
                for t in saved
            )
    except InputError:
        return len(saved)


def full_disk(tally: Tally, tmp: Path) -> None:
    for k, (slots, every, limit) in enumerate(FULL_DISK):
        d = tmp / f"disk{k}"
        d.mkdir()
        out = d / "s.h5"
        run = record(
            write_config(d, slots, every),
            out,
            "--items",
            "3",
            "--reps",
            "2",
            preexec_fn=file_size_limit(int(limit)),
        )
        saved, tb = run.saved_takes(), run.tracebacks()
        readable, ok = out, run.returncode == 1
        if rig("inspect", str(out)).returncode != 0:
            before, readable = _sha(out), d / "repaired.h5"
            fixed = rig("repair", str(out), "--out", str(readable))
            tb += fixed.stderr.count("Traceback")
            ok = ok and fixed.returncode == 0 and _sha(out) == before
        tally.add(ok, _lost(readable, saved), tb, f"full disk ring={slots} limit={limit:g}")
    d = tmp / "ring"
    d.mkdir()
    run = record(
        write_config(d, None, 2),
        d / "s.h5",
        "--items",
        "1",
        "--reps",
        "1",
        preexec_fn=file_size_limit(2_000_000),
    )
    tally.add(run.returncode == 1, 0, run.tracebacks(), "ring above the file-size limit")


def second_recorder(tally: Tally, tmp: Path) -> None:
    from tests.rig.test_daemon_e2e import Rig

    os.environ["HDF5_USE_FILE_LOCKING"] = "FALSE"
    d = tmp / "lock"
    d.mkdir()
    cfg, out = write_config(d, 2, 0), d / "s.h5"
    plan = ("--plan", "vcv", "--items", "3", "--reps", "2", "--no-prompt", "--no-console")
    first = Rig(cfg, out, *plan)
    first.wait_line(r"event=take-saved")
    second = record(cfg, out, "--items", "3", "--reps", "2", env=dict(os.environ))
    code = first.wait()
    saved = re.findall(r"take-saved take_id=(\S+) status=complete", first.log)
    ok = code == 0 and second.returncode == 3 and f"pid {first.proc.pid}" in second.stderr
    tb = second.tracebacks() + first.log.count("Traceback")
    tally.add(ok, _lost(out, saved) + (6 - len(saved)), tb, "second recorder")


def outputs(tally: Tally, tmp: Path) -> None:
    d = tmp / "outputs"
    d.mkdir()
    targets = d / "targets.csv"
    targets.write_text(CSV)
    existing = d / "curve.json"
    existing.write_text("precious")
    victim = d / "victim.h5"
    victim.write_bytes(b"\x89HDF\r\n\x1a\nraw")
    link = d / "link.csv"
    link.symlink_to(victim)
    hard = d / "hard.csv"
    os.link(targets, hard)
    cases = [
        ("--out", targets, ["--force"]),
        ("--csv", targets, ["--force"]),
        ("--plot", targets, ["--force"]),
        ("--csv", hard, ["--force"]),
        ("--out", existing, []),
        ("--csv", link, ["--force"]),
    ]
    watched = (targets, existing, victim)
    for opt, path, extra in cases:
        before = [_sha(p) for p in watched]
        r = subprocess_toolkit("synth", "--targets", str(targets), opt, str(path), *extra)
        lost = sum(a != _sha(p) for a, p in zip(before, watched))
        tally.add(r.returncode == 3, lost, r.stderr.count("Traceback"), f"synth {opt} {path}")


def metadata(tally: Tally, tmp: Path) -> None:
    from tests.faults.metadata_fuzz import all_cases

    for case in all_cases(tmp / "fuzz"):
        bad = [o for o in case.outcomes if not o.survived]
        tally.add(
            not bad,
            0,
            case.tracebacks,
            f"{case.file_kind}: {case.mutation}: {bad[0].describe() if bad else ''}",
        )


def command_line(tally: Tally, tmp: Path) -> None:

    from tests.faults.metadata_fuzz import (
        run_main,
        write_camera_session,
        write_crafted_take_id,
        write_simulated_pair,
    )
    from visemecap.calibration.model import save_camera_model
    from visemecap.rig.cli import main as rig_main
    from visemecap.simulators.boards import default_rig
    from visemecap.toolkit.cli import main as toolkit

    d = tmp / "cli"
    raw, analysis = write_simulated_pair(d / "sim")
    cams = write_camera_session(d / "cameras.h5")
    targets = d / "targets.csv"
    targets.write_text(CSV)
    model = save_camera_model(default_rig(), d / "cal.toml")
    (d / "afile").write_text("x")
    crafted = write_crafted_take_id(analysis, d / "crafted.analysis.h5")
    t, o = str(targets), str(d / "o")
    cases = [
        (toolkit, ["synth", "--targets", t, "--csv", f"{o}.csv", "--fps", "0"], 2),
        (toolkit, ["synth", "--targets", t, "--csv", f"{o}.csv", "--fps", "nan"], 2),
        (toolkit, ["synth", "--targets", t, "--plot", str(d / "x.csv")], 2),
        (toolkit, ["synth", "--library", "X"], 2),
        (toolkit, ["export", str(analysis), "--what", "pcs", "--format", "c3d"], 2),
        (toolkit, ["calibration", "report", str(model), "--png", str(d / "x.h5")], 2),
        (rig_main, ["view", str(raw), "--take", "vcv-aBa-r01", "--out", f"{o}.mp4"], 3),
        (rig_main, ["view", str(cams), "--take", "vcv-aNa-r01", "--out", f"{o}.mkv"], 0),
        (rig_main, ["view", str(cams), "--take", "../../x", "--out", f"{o}2.mkv"], 3),
        (rig_main, ["check", "--config", "sim", "--seconds", "-1"], 2),
        (toolkit, ["board", "render", "aprilgrid_6x5_30mm", "--out", str(d / "no/b.svg")], 3),
        (toolkit, ["simulate-corpus", "--out", str(d / "n1"), "--noise", "-1"], 2),
        (toolkit, ["simulate-corpus", "--out", str(d / "n2"), "--noise", "nan"], 2),
        (toolkit, ["simulate-corpus", "--out", str(d / "afile"), "--items", "1"], 3),
        (toolkit, ["labels", "export", str(crafted), "--textgrid", str(d / "a/b/tg")], 3),
        (toolkit, ["labels", "export", str(analysis), "--textgrid", str(d / "afile/tg")], 3),
        (toolkit, ["export", str(raw), "--what", "pcs"], 3),
    ]
    for main, argv, expected in cases:
        out = run_main(main, argv)
        tally.add(
            out.code == expected and (expected == 0 or "error:" in out.stderr),
            0,
            int(out.code is None or "Traceback" in out.stderr),
            out.describe(),
        )
    tally.add(
        not (d / "x.TextGrid").exists() and not (tmp / "x.TextGrid").exists(),
        0,
        0,
        "crafted take id wrote outside its folder",
    )


def killed_rig(tally: Tally, tmp: Path) -> None:
    import signal

    from tests.faults.test_killed_rig import _session_members
    from tests.rig.test_daemon_e2e import Rig

    d = tmp / "killed"
    d.mkdir()
    plan = ("--plan", "vcv", "--items", "3", "--reps", "2", "--no-prompt", "--no-console")
    r = Rig(write_config(d, None, 0), d / "s.h5", *plan)
    r.wait_line(r"event=take-saved")
    os.kill(r.proc.pid, signal.SIGKILL)
    r.wait()
    end = time.monotonic() + 90
    while _session_members(r.proc.pid) and time.monotonic() < end:
        time.sleep(0.2)
    time.sleep(0.5)
    gone = not _session_members(r.proc.pid)
    tally.add(gone, 0, r.log.count("Traceback"), "capture workers after the rig was killed")


def beats(tally: Tally, tmp: Path) -> None:
    from tests.faults.beat_faults import (
        items_problems,
        link_stats,
        port_failures,
        record,
        take_problems,
    )

    cases = [("forged, CRC16", dict(crc=True, forge=3)), ("forged, XOR8", dict(crc=False, forge=3))]
    cases += [
        (f"5 % dropped + 5 % corrupted, seed {k}", dict(crc=False, drop=0.05, corrupt=0.05, seed=k))
        for k in (1, 2, 3)
    ]
    for k, (what, kw) in enumerate(cases):
        d = tmp / f"beats{k}"
        d.mkdir()
        run = record(d, **kw)
        try:
            with RawSession.open(run.out) as s:
                problems = take_problems(s) + items_problems(s)
                stats = link_stats(s)
                port_lost = port_failures(s)
        except InputError as exc:
            tally.add(False, 2, run.log.count("Traceback"), f"beats: {what}: {exc}")
            continue
        rejected = sum(
            int(v)
            for k2, v in stats.items()
            if k2.startswith("rejected_") and "unstarted" not in k2
        )
        # every forged line rejected (a port failure of a loaded host loses its read's bytes)
        counted = rejected == run.forged or (port_lost and rejected <= run.forged)
        lost = len(problems)
        tally.add(
            run.returncode == 0 and counted,
            lost,
            run.log.count("Traceback"),
            f"beats: {what} {problems}",
        )


def bitrot(tally: Tally, tmp: Path) -> None:
    import json
    import signal

    from tests.faults.bitrot import copy_session, damage, video_config
    from tests.rig.test_daemon_e2e import Rig

    d = tmp / "bitrot"
    d.mkdir()
    run = record(video_config(d), d / "s.h5", "--items", "3", "--reps", "1")
    src, saved = d / "s.h5", run.saved_takes()
    clean = rig("inspect", "--verify", "--json", str(src))
    ok = clean.returncode == 0 and {t["status"] for t in json.loads(clean.stdout)["takes"]} == {
        "ok"
    }
    tally.add(ok and len(saved) == 3, 0, run.tracebacks(), "bitrot: clean session verifies")
    victim = saved[1]
    for what in ("2d", "images", "beats", "video"):
        path = copy_session(src, d / what)
        dataset = damage(path, what, victim)
        if what == "video":
            reader = subprocess_toolkit("retrack", str(path), "--out", str(d / what / "r.csv"))
        elif what == "beats":
            reader = _beats_reader(path, victim)
        elif what == "2d":
            reader = rig("export", str(path), "--what", "markers2d", "--take", victim)
        else:
            reader = rig("view", str(path), "--take", victim, "--out", str(d / what / "v.webm"))
        v = rig("inspect", "--verify", str(path))
        named = f"take {victim}" in v.stdout and dataset in v.stdout
        lost = (v.returncode == 0) + (reader.returncode == 0)
        tb = v.stderr.count("Traceback") + reader.stderr.count("Traceback")
        tally.add(
            v.returncode == 3 and named and reader.returncode == 3, lost, tb, f"bitrot {what}"
        )
    k = d / "killed"
    k.mkdir()
    plan = ("--plan", "vcv", "--items", "3", "--reps", "2", "--no-prompt", "--no-console")
    r = Rig(video_config(k), k / "s.h5", *plan, speed=100)  # 1.8 s takes: the kill lands inside one
    r.wait_line(r"event=take-saved", count=2)
    r.wait_line(r"event=take-begin", count=3)
    time.sleep(0.5)  # logged before the writer stores the start row (1.8 s takes: still in it)
    os.kill(r.proc.pid, signal.SIGKILL)
    r.wait()
    saved = re.findall(r"event=take-saved take_id=(\S+) status=complete", r.log)
    v = rig("inspect", "--verify", "--json", str(k / "s.h5"))
    st = {t["take_id"]: t for t in json.loads(v.stdout)["takes"]} if v.stdout else {}
    good = all(st.get(t, {}).get("status") == "ok" for t in saved)
    cut = [t for t in st.values() if t["take_status"] == "incomplete"]
    ok = v.returncode == 0 and good and cut and all(t["status"] == "unverified" for t in cut)
    tally.add(bool(ok), 0 if good else len(saved), 0, "bitrot: SIGKILL mid-take")


def _beats_reader(path: Path, take_id: str):
    """`rig export --what beats` reads every beat; a take's beats are read by the toolkit's
    loaders through RawSession.take_beats: run that in a child process, exit code as a CLI."""
    import subprocess

    code = (
        "import sys\n"
        "from visemecap.errors import InputError\n"
        "from visemecap.rig.session_file import RawSession\n"
        f"s = RawSession.open({str(path)!r})\n"
        "try:\n"
        f"    s.take_beats({take_id!r})\n"
        "except InputError as e:\n"
        "    print(e, file=sys.stderr); sys.exit(3)\n"
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def noise(tally: Tally, tmp: Path) -> None:
    import binascii

    import numpy as np

    from tests.faults.test_line_check import BODY, TRIALS, flipped_bodies, xor_theory
    from visemecap.rig.metronome.beat_sequence import BeatSequence
    from visemecap.rig.metronome.protocol import (
        CRC16,
        XOR8,
        Message,
        decode_line,
        parse_uint32,
    )

    n0, t0 = (int(w) for w in BODY.split()[1:])
    for p, seed in ((0.01, 1), (0.05, 2)):
        bodies = flipped_bodies(p, TRIALS, seed)
        changed = (bodies != np.frombuffer(BODY, np.uint8)).any(axis=1)
        for check in (XOR8, CRC16):
            want = check.of(BODY)
            if check is XOR8:
                passed = np.bitwise_xor.reduce(bodies, axis=1) == want
            else:
                passed = np.array([binascii.crc_hqx(b.tobytes(), 0xFFFF) == want for b in bodies])
            passed &= changed
            forged = 0
            for b in bodies[passed]:  # through the rig's own parser, with the intact check
                msg = decode_line(bytes(b) + b"*%0*X" % (check.digits, want), (check,))
                words = (msg.word, *msg.args) if isinstance(msg, Message) else ()
                if len(words) != 3 or words[0] != "BEAT" or None in map(parse_uint32, words[1:]):
                    continue
                seq = BeatSequence()
                seq.tempo(600)
                seq.started(t0 - 100_000 * n0)
                seq.check(n0 - 1, t0 - 100_000)  # the beat before, as the link saw it
                forged += seq.check(int(words[1]), int(words[2])).accepted
            theory = (
                f" (formula {xor_theory(p, len(BODY)) * TRIALS:.0f})"
                if check is XOR8
                else f" (2^-16 of them: {changed.sum() / 2**16:.1f})"
            )
            print(
                f"noise p={p:g}: {check.name} passed {int(passed.sum())} of {int(changed.sum())} "
                f"damaged lines{theory}; accepted as a wrong beat after the number check: {forged}",
                flush=True,
            )
            if check is CRC16:  # the rig's check with the project's devices; XOR8 for comparison
                tally.add(True, forged, 0, f"noise p={p:g}: {forged} wrong beats accepted")


def subprocess_toolkit(*args):
    import subprocess

    cmd = [
        sys.executable,
        "-c",
        "import sys; from visemecap.toolkit.cli import main; sys.exit(main())",
    ]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=120)


PARTS = {
    "full-disk": full_disk,
    "second-recorder": second_recorder,
    "outputs": outputs,
    "metadata": metadata,
    "command-line": command_line,
    "killed-rig": killed_rig,
    "beats": beats,
    "bitrot": bitrot,
    "noise": noise,
}


def main() -> None:
    chosen = sys.argv[1:] or list(PARTS)
    unknown = [p for p in chosen if p not in PARTS]
    if unknown:
        sys.exit(f"unknown part(s) {', '.join(unknown)}; choose from {', '.join(PARTS)}")
    tally = Tally()
    with tempfile.TemporaryDirectory(prefix="visemecap-faults-") as tmp:
        for part in chosen:
            PARTS[part](tally, Path(tmp))
    print(f"parts: {', '.join(chosen)}")
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"faults tried: {tally.tried} (load average {load})")
    print(f"faults survived: {tally.survived}")
    print(
        f"data lost: {tally.lost} (takes logged saved but not complete, inputs changed, "
        "damaged takes read as good)"
    )
    print(f"tracebacks: {tally.tracebacks}")


if __name__ == "__main__":
    main()

"""Fault-injection counts: faults tried, survived, data lost, tracebacks (goal: 0 lost, 0
tracebacks), over the cases tests/faults covers:

- a full disk (RLIMIT_FSIZE) at several points of a session, 2-slot and default capture ring,
  and a ring above the limit: survived = documented exit code, every take logged saved is
  complete with its beats and frames (after `rig repair` if the file needs it), the original
  unchanged by the repair;
- a second `rig record` of a live session with HDF5 file locking off: survived = exit 3 naming
  the first recorder's pid and all the first one's takes complete;
- outputs pointed at an input, an existing file, a symlink: survived = exit 3, nothing changed.

    .venv/bin/python benchmarks/faults.py
"""

from __future__ import annotations

import hashlib
import os
import re
import sys
import tempfile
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


def subprocess_toolkit(*args):
    import subprocess

    cmd = [
        sys.executable,
        "-c",
        "import sys; from visemecap.toolkit.cli import main; sys.exit(main())",
    ]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=120)


def main() -> None:
    tally = Tally()
    with tempfile.TemporaryDirectory(prefix="visemecap-faults-") as tmp:
        full_disk(tally, Path(tmp))
        second_recorder(tally, Path(tmp))
        outputs(tally, Path(tmp))
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"faults tried: {tally.tried} (load average {load})")
    print(f"faults survived: {tally.survived}")
    print(f"data lost: {tally.lost} (takes logged saved but not complete, inputs changed)")
    print(f"tracebacks: {tally.tracebacks}")


if __name__ == "__main__":
    main()

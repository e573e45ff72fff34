"""The command line that runs ``rig`` in a fresh interpreter, for tests that need it in a
subprocess of its own (signals, stdin, a second process holding a file)."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

#: ``rig`` run by this interpreter (the worktree's environment, whatever is on PATH).
RIG = [sys.executable, "-c", "import sys; from visemecap.rig.cli import main; sys.exit(main())"]


def rig_record(config: str | Path, out: str | Path, *args: str) -> list[str]:
    """``rig record --config CONFIG --out OUT ARGS...`` as a subprocess command line."""
    return [*RIG, "record", "--config", str(config), "--out", str(out), *args]


#: The ``[metronome]`` tables of a rig config for the simulated metronome: quick sync, a
#: lock timeout that tolerates a loaded machine, a 150 ppm crystal with 0.1-2 ms jitter, and
#: a loose lock bound (these tests are about cameras and files, not the clock: the takes start
#: within a second or two instead of after the 0.5 ms lock, which on a busy machine can take
#: longer than a replayed video lasts).
SIM_METRONOME_TOML = """[metronome]
port = "sim"
sync_interval_s = 0.1
lock_timeout_s = 15
lock_bound_ms = 5.0
[metronome.sim]
ppm = 150.0
jitter_ms = [0.1, 2.0]
"""


def one_take_each(speed: float | str, *plan: str) -> list[str]:
    """``rig record`` arguments for one repetition of the first item of each kind at
    ``speed`` times real time, with no prompt (``plan``, e.g. ``"--plan", "all"``, goes
    between the speed and the items)."""
    return ["--speed", str(speed), *plan, "--items", "1", "--reps", "1", "--no-prompt"]


def spawn_collected(cmd: list[str]) -> tuple[subprocess.Popen, list[str], list[str]]:
    """Start ``cmd`` in a session of its own with pipes for stdin, stdout and stderr.

    Returns the process and the lists its stdout and stderr lines (newline stripped) are
    appended to as they come, by a reader thread each (stdin is left to the caller)."""
    proc = subprocess.Popen(
        cmd,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    out: list[str] = []
    err: list[str] = []
    for stream, into in ((proc.stdout, out), (proc.stderr, err)):
        threading.Thread(target=_pump, args=(stream, into), daemon=True).start()
    return proc, out, err


def _pump(stream, into: list[str]) -> None:
    for line in stream:
        into.append(line.rstrip("\n"))

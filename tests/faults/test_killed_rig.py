"""`rig record` killed with SIGKILL mid-session: its capture workers notice at their next send
and exit without printing a traceback (they used to print BrokenPipeError tracebacks)."""

import os
import signal
import time
from pathlib import Path

from tests.faults.rig_runs import write_config
from tests.rig.test_daemon_e2e import Rig


def _session_members(sid: int) -> list[int]:
    """Processes of the session ``sid`` (the killed rig started one of its own)."""
    pids = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if os.getsid(int(p.name)) == sid and int(p.name) != sid:
                    pids.append(int(p.name))
            except (ProcessLookupError, PermissionError):
                pass
    return pids


def test_capture_workers_exit_quietly_when_the_rig_is_killed(tmp_path):
    cfg = write_config(tmp_path, None, 0)
    plan = ("--plan", "vcv", "--items", "3", "--reps", "2", "--no-prompt", "--no-console")
    rig = Rig(cfg, tmp_path / "s.h5", *plan)
    rig.wait_line(r"event=take-saved")
    sid = rig.proc.pid
    os.kill(sid, signal.SIGKILL)
    rig.wait()
    end = time.monotonic() + 90
    while _session_members(sid) and time.monotonic() < end:
        time.sleep(0.2)
    assert not _session_members(sid), "capture workers still running after the rig died"
    time.sleep(0.5)  # the stderr pump reads the last lines
    assert "Traceback" not in rig.log and "BrokenPipeError" not in rig.log, rig.log[-3000:]


def test_the_virtual_metronome_folders_of_dead_rigs_are_removed(tmp_path, monkeypatch):
    import subprocess
    import sys
    import tempfile

    from visemecap.rig.daemon import SIM_FOLDER_PREFIX, virtual_metronome_folder

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # its pid is free now
    stale = tmp_path / f"{SIM_FOLDER_PREFIX}{dead.pid}-abc"
    (stale / "sub").mkdir(parents=True)
    alive = tmp_path / f"{SIM_FOLDER_PREFIX}{os.getpid()}-def"
    alive.mkdir()
    foreign = tmp_path / f"{SIM_FOLDER_PREFIX}xyz"  # no pid in its name: not ours to judge
    foreign.mkdir()
    folder = virtual_metronome_folder()
    try:
        assert not stale.exists() and alive.exists() and foreign.exists()
        assert Path(folder.name).name.startswith(f"{SIM_FOLDER_PREFIX}{os.getpid()}-")
    finally:
        folder.cleanup()

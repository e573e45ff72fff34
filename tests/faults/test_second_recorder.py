"""One recorder per session file, with HDF5's own file locking off (as on NFS): the rig's lock
refuses a second `rig record` (exit 3, naming the first one's pid) and `rig inspect` of the
live file, leaves the first recorder's takes untouched, and dies with its process."""

from __future__ import annotations

import os
import re
import signal

from tests.faults.rig_runs import record, rig, write_config
from tests.rig.test_daemon_e2e import Rig
from tests.rig.test_daemon_faults import kill_tree
from visemecap.rig.session_file import RawSession
from visemecap.rig.session_file.lock import SessionLock, lock_path, recorder_of


def plan(reps: int) -> tuple[str, ...]:
    return ("--plan", "vcv", "--items", "3", "--reps", str(reps), "--no-prompt", "--no-console")


def _first_recorder_with_a_take(tmp_path, monkeypatch, reps: int = 2):
    """Start a recorder (3 items x ``reps``) with HDF5's file locking off and wait for its
    first complete take.

    Returns the config path, the session path and the running recorder (killed, and the
    failure raised, if it never saves a take)."""
    monkeypatch.setenv("HDF5_USE_FILE_LOCKING", "FALSE")
    cfg = write_config(tmp_path, ring_slots=2, store_every=0)
    out = tmp_path / "s.h5"
    first = Rig(cfg, out, *plan(reps))
    try:
        first.wait_line(r"event=take-saved .*status=complete")
    except BaseException:
        kill_tree(first)
        raise
    return cfg, out, first


def test_a_second_recorder_is_refused_and_the_first_keeps_its_takes(tmp_path, monkeypatch):
    # 12 takes: the first recorder must still be recording when `rig inspect` looks at the
    # file after the second recorder was refused (with 6 a busy machine let it finish first)
    cfg, out, first = _first_recorder_with_a_take(tmp_path, monkeypatch, reps=4)
    try:
        second = record(cfg, out, "--items", "3", "--reps", "2", env=dict(os.environ))
        assert second.returncode == 3, second.stderr[-3000:]
        assert f"another recorder (pid {first.proc.pid} on" in second.stderr
        assert "Traceback" not in second.stderr
        live = rig("inspect", str(out))
        assert live.returncode == 3 and f"pid {first.proc.pid}" in live.stderr
        assert first.wait() == 0, first.log
    finally:
        if first.proc.poll() is None:
            kill_tree(first)
    saved = set(re.findall(r"take-saved take_id=(\S+) status=complete", first.log))
    assert len(saved) == 12
    with RawSession.open(out) as s:
        takes = {t.take_id: t for t in s.takes}
        assert {k for k, t in takes.items() if t.status == "complete"} == saved
        assert {t.segment for t in takes.values()} == {0}  # the second never opened it
        assert [seg.mode for seg in s.segments()] == ["create"]
        for take_id in saved:
            assert len(s.take_beats(take_id)) == 4
    assert recorder_of(out) is None  # released at exit


def test_the_lock_dies_with_a_killed_recorder_and_resume_works(tmp_path, monkeypatch):
    cfg, out, first = _first_recorder_with_a_take(tmp_path, monkeypatch)
    try:
        assert recorder_of(out) == f"pid {first.proc.pid} on {os.uname().nodename}"
    finally:
        kill_tree(first)
    assert first.proc.returncode == -signal.SIGKILL
    assert lock_path(out).exists() and recorder_of(out) is None
    again = record(cfg, out, "--items", "3", "--reps", "2", env=dict(os.environ))
    assert again.returncode == 0, again.stderr[-3000:]
    with RawSession.open(out) as s:
        assert sum(t.status == "complete" for t in s.takes) == 6


def test_session_lock_in_one_process(tmp_path):
    session = tmp_path / "x.h5"
    held = SessionLock.acquire(session)
    try:
        assert recorder_of(session) is None  # this process's own lock does not count
        assert lock_path(session).read_text().split()[0] == str(os.getpid())
    finally:
        held.release()
    again = SessionLock.acquire(session)  # released: can be taken again
    again.release()

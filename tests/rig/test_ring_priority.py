"""Priorities of the frame path: capture workers (and the threads that take their frames)
ahead of the video encoders, the encoders ahead of other work, where the rig may raise
priorities; without the permission everything stays as it was."""

import os
import subprocess
import sys
import threading

from visemecap.rig.ring import CAPTURE_NICE, CaptureWorker, raise_priority, set_priority
from visemecap.rig.video import ENCODER_NICE, VideoRecorder


def may_raise(nice: int) -> bool:
    """Whether a process started from here may lower its nice value to ``nice``."""
    code = f"import os; os.setpriority(os.PRIO_PROCESS, 0, {nice})"
    return subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0


def in_thread(fn):
    """``fn()`` in a new thread (a nice value set there leaves this one's alone)."""
    out = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join()
    return out[0]


def test_live_capture_worker_runs_ahead_and_encoder_behind_it():
    """A worker asked for the capture priority gets it (the daemon asks for live cameras'),
    one not asked keeps its parent's; an encoder started from a thread at the capture
    priority steps back to its own, one started from an ordinary thread keeps that."""
    own = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    uri = "sim:speaker?camera=left&pace=fast"
    live = CaptureWorker(uri, "left", n_slots=4, nice=CAPTURE_NICE)
    plain = CaptureWorker(uri, "left", n_slots=4)
    encoders = [VideoRecorder("left", "ffvhuff", 64, 48, 300.0, n_slots=4) for _ in range(2)]
    live.start()
    plain.start()
    in_thread(lambda: (set_priority(CAPTURE_NICE), encoders[0].start()))
    encoders[1].start()
    try:
        nice = [os.getpriority(os.PRIO_PROCESS, p._proc.pid) for p in (live, plain, *encoders)]
    finally:
        for p in (live, plain, *encoders):
            p.stop()
    assert nice[:2] == [live.nice, plain.nice]  # what the workers reported at start
    if may_raise(CAPTURE_NICE):
        assert nice == [CAPTURE_NICE, own, ENCODER_NICE, own]
    else:
        assert nice == [own, own, own, own]
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == own  # untouched


def test_raise_priority_only_raises():
    own = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    if may_raise(CAPTURE_NICE - 5):
        # a thread already above the capture priority keeps its own
        assert in_thread(lambda: (set_priority(CAPTURE_NICE - 5), raise_priority())[1]) == (
            CAPTURE_NICE - 5
        )
        assert in_thread(raise_priority) == CAPTURE_NICE
    else:
        assert in_thread(raise_priority) == own  # no permission: nothing changes
    # lowering one's own priority is always allowed
    assert in_thread(lambda: set_priority(own + 3)) == own + 3
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == own


def test_session_group_is_raised_for_the_recording_where_linux_has_autogroups():
    """A thread's nice value counts only inside its session's group: the rig raises the
    group while it records and gives it back as it was (tried in a new session, so this
    one's group stays as it is)."""
    code = (
        "import os; from visemecap.rig.ring import CAPTURE_NICE, session_priority\n"
        "groups = os.path.exists('/proc/self/autogroup')\n"
        "read = lambda: open('/proc/self/autogroup').read().split()[-1] if groups else None\n"
        "before = read()\n"
        "with session_priority() as during:\n"
        "    seen = read()\n"
        "print(groups, before, during, seen, read())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, start_new_session=True
    )
    groups, before, during, seen, after = out.stdout.split()
    if groups == "False":
        assert during == "None"
        return
    assert during == seen and after == before
    if may_raise(CAPTURE_NICE):
        assert int(during) == CAPTURE_NICE
    else:
        assert during == before  # left as it was


def test_session_group_is_given_back_when_the_rig_is_killed(tmp_path):
    """``kill -9`` of a rig in its ``session_priority`` block: the group's nice value comes
    back as it was (seen through another process of the same session, which outlives it)."""
    import signal
    import time

    if not os.path.exists("/proc/self/autogroup") or not may_raise(CAPTURE_NICE):
        import pytest

        pytest.skip("needs Linux autogroups and the right to raise priority")
    code = (
        "import subprocess, sys, time\n"
        "from visemecap.rig.ring import session_priority\n"
        "other = subprocess.Popen(['sleep', '60'])\n"
        "print(other.pid, flush=True)\n"
        "with session_priority() as during:\n"
        "    print(during, flush=True)\n"
        "    time.sleep(60)\n"
    )
    rig = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, start_new_session=True
    )
    other = int(rig.stdout.readline())
    group = f"/proc/{other}/autogroup"

    def nice() -> int:
        with open(group) as f:
            return int(f.read().split()[-1])

    try:
        assert int(rig.stdout.readline()) == CAPTURE_NICE == nice()
        os.kill(rig.pid, signal.SIGKILL)
        rig.wait()
        deadline = time.monotonic() + 10
        while nice() != 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert nice() == 0
    finally:
        os.kill(other, signal.SIGKILL)

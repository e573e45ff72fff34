"""The machine's own stalls: the independent sleeper notes a stall it suffers, in the window
asked for, and ``rig check`` reports it against the cameras' driver buffers."""

import os
import signal
import time

import numpy as np
import pytest

from visemecap.rig.host_stalls import LATE_MS, HostStalls, StallWitness, steal_ticks


def test_the_sleeper_notes_a_stall_of_its_own_and_only_in_the_window():
    """The sleeper stopped for 150 ms (SIGSTOP, as a host that takes the CPU away) wakes about
    150 ms late once; a window that ends before the stall does not contain it."""
    with StallWitness() as w:
        time.sleep(0.2)  # the sleeper is up
        before = time.monotonic_ns()
        os.kill(w._proc.pid, signal.SIGSTOP)
        time.sleep(0.15)
        os.kill(w._proc.pid, signal.SIGCONT)
        time.sleep(0.1)
    got = w.stalls()
    assert got.longest_ms == pytest.approx(150.0, abs=40.0)
    assert got.longer_than(100.0) == 1
    assert np.all(got.late_ms > LATE_MS)
    assert got.sleeper == "SCHED_FIFO" or got.sleeper.startswith("nice ")
    assert got.steal_ms >= 0.0
    assert w.stalls(t1_ns=before).longer_than(100.0) == 0


def test_summary_counts_the_stalls_longer_than_the_buffers():
    s = HostStalls(12.0, "SCHED_FIFO", np.array([6.0, 40.0, 8.0, 90.0]))
    line = s.summary(33.3, "the cameras' driver buffers")
    assert "late 4 times, longest 90.0 ms, 2 of them longer than the cameras' driver" in line
    assert "took 12 ms of CPU" in line
    assert "longer than" not in HostStalls(0.0, "nice 0", np.zeros(0)).summary()


def test_steal_ticks_count_up():
    a = steal_ticks()
    assert steal_ticks() >= a >= 0


def test_rig_check_compares_the_stalls_with_the_shortest_buffers_of_its_live_cameras():
    """``rig check``'s host line: the shortest time a live camera's driver buffers hold (a
    60 fps virtual camera with 10 buffers: 167 ms; 300 fps with 4: 13 ms), a warning when a
    stall outlasted it; replays (``pace=fast``) hold nothing to lose."""
    from visemecap.rig.cli.check import _host_lines
    from visemecap.rig.config import CameraConfig

    cams = [
        CameraConfig(name="a", uri="sim:speaker?camera=left&fps=60"),
        CameraConfig(name="b", uri="sim:speaker?camera=right&fps=300&buffers=4"),
        CameraConfig(name="c", uri="sim:speaker?camera=left&pace=fast"),
    ]
    calm = HostStalls(3.0, "SCHED_FIFO", np.array([6.0]))
    (line,) = _host_lines(cams[:1], calm)
    assert line.endswith("0 of them longer than the cameras' driver buffers (167 ms)")
    assert line.startswith(("host (a virtual machine): ", "host (no hypervisor seen): "))
    stalled = HostStalls(3.0, "SCHED_FIFO", np.array([6.0, 20.0]))
    (line,) = _host_lines(cams, stalled)
    assert "1 of them longer than the cameras' driver buffers (13 ms)" in line
    assert "WARNING: the whole machine stopped for longer" in line
    (line,) = _host_lines(cams[2:], stalled)
    assert "longer than" not in line and "WARNING" not in line

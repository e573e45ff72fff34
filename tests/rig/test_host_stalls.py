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


def test_rig_check_reports_the_hosts_stalls_against_the_cameras_buffers():
    """``rig check`` on the shipped sim config (60 fps virtual cameras, 10 driver buffers:
    167 ms) prints the host's line with that tolerance."""
    import re
    import subprocess

    from tests.rig_process import RIG

    run = subprocess.run(
        [*RIG, "check", "--config", "sim", "--seconds", "1"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    m = re.search(
        r"^host \((a virtual machine|no hypervisor seen)\): the host took \d+ ms of CPU "
        r"\(steal\); a 1 ms sleeper at .+ woke more than 5 ms late \d+ times, longest "
        r"[\d.]+ ms, \d+ of them longer than the cameras' driver buffers \((\d+) ms\)$",
        run.stdout,
        re.M,
    )
    assert m, run.stdout
    assert int(m.group(2)) == 167

"""The throughput benchmark's console browser runs as an operator's would: in a session of
its own and unable to raise its threads' priority (Chromium started by root raises its
display threads to nice -8, next to the capture threads at -10)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import psutil

from tests.rig.conftest import require_browser
from visemecap.rig.console.browser import PlainChromium, without_priority_rights


def _nice_of(cmd: str, **popen) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", cmd], capture_output=True, text=True, timeout=60, **popen
    )


def test_a_child_without_priority_rights_cannot_raise_its_priority():
    raise_it = (
        "import os; os.setpriority(os.PRIO_PROCESS, 0, -5); "
        "print(os.getpriority(os.PRIO_PROCESS, 0))"
    )
    cut = _nice_of(raise_it, preexec_fn=without_priority_rights)
    assert cut.returncode != 0 and "PermissionError" in cut.stderr, cut
    if os.geteuid() == 0:  # root may, as the control shows
        free = _nice_of(raise_it)
        assert free.returncode == 0 and free.stdout.strip() == "-5", free
    # lowering the priority stays allowed
    lower = _nice_of("import os; print(os.nice(3))", preexec_fn=without_priority_rights)
    assert lower.returncode == 0 and int(lower.stdout) >= 3, lower


def _threads_nice(pid: int) -> list[int]:
    """The nice value of every thread of process ``pid`` and its descendants."""
    root = psutil.Process(pid)
    out = []
    for p in [root, *root.children(recursive=True)]:
        try:
            for t in p.threads():
                out.append(os.getpriority(os.PRIO_PROCESS, t.id))
        except (psutil.Error, OSError):
            pass
    return out


def _settled(browser: PlainChromium, timeout_s: float = 20.0) -> list[int]:
    """Thread priorities once the browser has its renderer (its threads set their priority
    as they start)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if len(psutil.Process(browser.process.pid).children(recursive=True)) >= 2:
            time.sleep(1.0)
            return _threads_nice(browser.process.pid)
        time.sleep(0.1)
    raise AssertionError("chromium started no child processes within 20 s")


def test_the_operators_browser_has_its_own_session_and_no_raised_threads():
    require_browser()
    with PlainChromium(["about:blank"]) as b:
        assert os.getsid(b.process.pid) != os.getsid(0)
        nice = _settled(b)
        assert nice and min(nice) >= 0, sorted(nice)
    if os.geteuid() == 0:  # the control: as root, Chromium raises some of its threads
        with PlainChromium(["about:blank"], as_operator=False) as b:
            assert os.getsid(b.process.pid) == os.getsid(0)
            nice = _settled(b)
            assert min(nice) < 0, sorted(nice)

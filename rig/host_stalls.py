"""Stalls of the machine itself: what no process on it can avoid.

A camera's driver holds a few frames for a reader that is late (10 at most through OpenCV:
33 ms at 300 fps). When the whole machine stops for longer, frames are lost whatever the rig's
priorities: on a virtual machine the host may take the CPUs away (``steal`` in
``/proc/stat``) or wake an idle one late. :class:`StallWitness` measures both while something
else runs: the CPU time the host took, and the wake-ups of an independent 1 ms sleeper at the
highest scheduling class it may have (``SCHED_FIFO`` where allowed: no thread of the machine's
own load can keep it from running) that came more than 5 ms late. It costs about 3 % of a core
(a thousand wake-ups a second).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass

import numpy as np

#: a wake-up this much later than asked is noted (ms)
LATE_MS = 5.0

_SLEEPER = r"""
import json, os, select, sys, time
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    kind = "SCHED_FIFO"
except OSError:
    kind = f"nice {os.nice(0)}"
late = []
while True:
    t = time.monotonic_ns()
    if select.select([sys.stdin], [], [], 0.001)[0]:
        break
    now = time.monotonic_ns()
    if now - t > 1_000_000 + int(LATE_MS * 1e6):
        late.append((now, (now - t) / 1e6 - 1.0))
print(json.dumps({"kind": kind, "late": late}))
""".replace("LATE_MS", repr(LATE_MS))


@dataclass(frozen=True)
class HostStalls:
    """What :class:`StallWitness` saw between two host times.

    Attributes
    ----------
    steal_ms : float
        CPU time the host took from this machine, all CPUs together, over the whole
        witness (ms).
    sleeper : str
        The sleeper's scheduling class (``SCHED_FIFO`` or its nice value).
    late_ms : np.ndarray
        ``(n,)`` how late each late wake-up in the window came (ms), in time order.
    """

    steal_ms: float
    sleeper: str
    late_ms: np.ndarray

    @property
    def longest_ms(self) -> float:
        return float(self.late_ms.max()) if len(self.late_ms) else 0.0

    def longer_than(self, ms: float) -> int:
        """How many stalls were longer than ``ms`` (for example a driver's buffers)."""
        return int((self.late_ms > ms).sum())

    def summary(self, tolerance_ms: float | None = None, what: str = "the driver's buffers") -> str:
        """One line; with ``tolerance_ms``, how many stalls outlasted ``what``."""
        line = (
            f"the host took {self.steal_ms:.0f} ms of CPU (steal); a 1 ms sleeper at "
            f"{self.sleeper} woke more than {LATE_MS:g} ms late {len(self.late_ms)} times, "
            f"longest {self.longest_ms:.1f} ms"
        )
        if tolerance_ms is not None:
            line += f", {self.longer_than(tolerance_ms)} of them longer than {what} "
            line += f"({tolerance_ms:.0f} ms)"
        return line


class StallWitness:
    """Context manager: the sleeper runs in a process of its own for the ``with`` block;
    :meth:`stalls` then gives what it saw."""

    def __enter__(self) -> StallWitness:
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _SLEEPER],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self._steal0 = steal_ticks()
        return self

    def __exit__(self, *exc) -> None:
        self._steal_ms = (steal_ticks() - self._steal0) * 1e3 / os.sysconf("SC_CLK_TCK")
        out, _ = self._proc.communicate("stop\n", timeout=10)
        got = json.loads(out)
        self._kind = got["kind"]
        self._late = np.array(got["late"], dtype=np.float64).reshape(-1, 2)

    def stalls(self, t0_ns: int | None = None, t1_ns: int | None = None) -> HostStalls:
        """The late wake-ups between host times ``t0_ns`` and ``t1_ns`` (``CLOCK_MONOTONIC``
        ns; all of them by default)."""
        t = self._late[:, 0]
        keep = np.ones(len(t), bool)
        if t0_ns is not None:
            keep &= t >= t0_ns
        if t1_ns is not None:
            keep &= t <= t1_ns
        return HostStalls(self._steal_ms, self._kind, self._late[keep, 1])


def steal_ticks() -> int:
    """CPU time the host took from this machine since boot, all CPUs (clock ticks); 0 where
    the kernel does not count it."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return 0
    return int(fields[8]) if len(fields) > 8 else 0


def is_virtual_machine() -> bool:
    """Whether the CPU says it runs under a hypervisor (the ``hypervisor`` flag)."""
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("flags") and " hypervisor" in line for line in f.readlines())
    except OSError:
        return False

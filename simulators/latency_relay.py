"""A USB bridge's latency in front of a serial device that has none (the simavr harness).

:class:`LatencyRelay` opens a device's pty and offers a new one: every line (up to ``\\n``)
crosses it after a uniform 0.1-5 ms latency that stays first in, first out in each
direction, what a USB-serial bridge and the host's stack add in front of a UART. Bytes are
forwarded only by whole lines, so a line is never split across two deliveries. It announces
the device's USB ids (``usb_ids``) for its own pty, so ``transport = "auto"`` sees the same
board through it.
"""

from __future__ import annotations

import heapq
import itertools
import os
import random
import select
import threading
import time
import tty

from visemecap.rig.metronome.transport import USB_IDS_ENV, register_usb_ids
from visemecap.simulators.metronome_transports import FifoLatency


class LatencyRelay:
    """Relay ``device_path`` to a new pty (:attr:`port`) with FIFO line latency.

    Parameters
    ----------
    device_path : str
        The device's pty.
    latency_ms : (float, float)
        Latency range each way, ms.
    usb_ids : (int, int), optional
        USB ids to announce for :attr:`port`.
    seed : int
    """

    def __init__(self, device_path: str, latency_ms=(0.1, 5.0), usb_ids=None, seed: int = 0):
        rng = random.Random(seed)
        self.device_path, self.usb_ids = device_path, usb_ids
        self._out = FifoLatency(*latency_ms, rng=random.Random(rng.random()))
        self._back = FifoLatency(*latency_ms, rng=random.Random(rng.random()))
        self._stop = threading.Event()
        self._events: list = []
        self._seq = itertools.count()
        self.port = ""

    def start(self) -> LatencyRelay:
        self._dev = os.open(self.device_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self._dev)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        register_usb_ids(self.port, self.usb_ids)
        self._thread = threading.Thread(target=self._serve, name="latency-relay", daemon=True)
        self._thread.start()
        return self

    def usb_ids_env(self) -> dict[str, str]:
        if self.usb_ids is None:
            return {}
        return {USB_IDS_ENV: f"{self.port}={self.usb_ids[0]:04x}:{self.usb_ids[1]:04x}"}

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        register_usb_ids(self.port, None)
        for fd in (self._dev, self._master, self._slave):
            os.close(fd)

    def __enter__(self) -> LatencyRelay:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _serve(self) -> None:
        pending = {self._master: b"", self._dev: b""}
        route = {self._master: (self._dev, self._out), self._dev: (self._master, self._back)}
        while not self._stop.is_set():
            now = time.monotonic_ns()
            while self._events and self._events[0][0] <= now:
                _, _, fd, data = heapq.heappop(self._events)
                try:
                    os.write(fd, data)
                except OSError:  # nobody reads that side: lost, as on a real port
                    pass
            wait = 0.05
            if self._events:
                wait = min(wait, max(0.0, (self._events[0][0] - time.monotonic_ns()) / 1e9))
            ready, _, _ = select.select(list(pending), [], [], wait)
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                except OSError:
                    continue
                t = time.monotonic_ns()
                buf = pending[fd] + data
                *lines, pending[fd] = buf.split(b"\n")
                to, latency = route[fd]
                for line in lines:
                    heapq.heappush(
                        self._events, (latency.delay(t), next(self._seq), to, line + b"\n")
                    )

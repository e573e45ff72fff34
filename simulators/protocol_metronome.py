"""A protocol-v1 metronome written from ``docs/metronome.md`` alone, on any transport.

An implementation independent of the project's own virtual metronome
(``simulators.metronome``), so that the two can disagree: it follows only the wire protocol
(lines ``BODY*HH\\n``, the commands HELLO, TEMPO, START, STOP, TIME and unasked BEATs) and
models the path of its bytes with a :mod:`~visemecap.simulators.metronome_transports`
transport (bare pty, UART behind a USB bridge, native USB).

Device clock. The 32-bit µs counter is a known line in host ``CLOCK_MONOTONIC`` ns::

    unwrapped(h) = start_us + floor((h - h0) * (1 + ppm * 1e-6) / 1000)     (µs)
    counter(h)   = unwrapped(h) mod 2**32

so the host instant of any device time is exact (:meth:`ProtocolMetronome.host_ns_of`), and
every beat's truth is logged in :attr:`ProtocolMetronome.truth` as
``DeviceBeat(n, device_us, device_us_unwrapped, host_ns)``.

Timing. One thread serves the pty master. A host line read at ``t`` reaches the device at
``transport.to_device(t, len)``; a ``TIME`` request is stamped with the counter at that
instant, and the reply leaves at ``transport.to_host(stamp, len)``. Scheduled instants come
from the transport, never from when the thread happens to run, so a late thread only delays
a write (the host then sees a slower round trip, never an impossible one).

Choices where the protocol leaves room (they differ from the project's firmware on purpose):
``OK START <t>`` reports the device time START was applied and beat 0 comes ``first_beat_ms``
(20) later (with the frame trigger on: on the first pulse from then); ``TEMPO`` while running
restarts the spacing from the next beat; the frame trigger extension (``CAPS`` answers
``FRAMES``) anchors a new pulse train 10 ms ahead when stopped. It has no pins: the pulse
trains it announced are in :attr:`ProtocolMetronome.frame_trains` as ``(fps, anchor_us)``.

Line check extension: with ``crc`` (the default with ``frames``) ``CAPS`` also names
``CRC16``; ``CRC16 ON`` switches it to ``BODY*HHHH`` lines (CRC-16/CCITT-FALSE), the reply
``OK CRC16 ON`` being the first; from then it drops every XOR-framed line but ``HELLO``, which
returns it to XOR framing.

Faults: ``garbage_per_s`` lines of junk (printable text without a valid checksum, or binary
noise) at random instants; ``corrupt_rate`` of the replies (never BEAT lines, so every beat
can be scored) sent with a wrong checksum, which the host must drop.

CLI::

    python -m visemecap.simulators.protocol_metronome --transport usb --ppm 3000 \\
        --start-us 4294000000 --link /tmp/metro --truth truth.csv
"""

from __future__ import annotations

import argparse
import binascii
import heapq
import itertools
import math
import os
import random
import select
import signal
import sys
import threading
import time
import tty
from dataclasses import dataclass

from visemecap.rig.genlock import SIM_CLOCK_ENV
from visemecap.rig.metronome.transport import USB_IDS_ENV, register_usb_ids
from visemecap.simulators.metronome_transports import Transport, make_transport

COUNTER = 2**32


def checksum(body: bytes) -> str:
    """XOR of the body's bytes, two upper-case hex digits."""
    x = 0
    for c in body:
        x ^= c
    return f"{x:02X}"


def crc_ccitt_false(body: bytes) -> str:
    """CRC-16/CCITT-FALSE of the body (poly 0x1021, init 0xFFFF; the standard library's
    ``binascii.crc_hqx`` with that initial value), four upper-case hex digits."""
    return f"{binascii.crc_hqx(body, 0xFFFF):04X}"


def frame(body: str, crc: bool = False) -> bytes:
    b = body.encode("ascii")
    return b + b"*" + (crc_ccitt_false(b) if crc else checksum(b)).encode() + b"\n"


@dataclass(frozen=True)
class DeviceBeat:
    """A beat as the device made it: number, counter (raw, unwrapped; µs) and the host
    ``CLOCK_MONOTONIC`` ns that device instant corresponds to (the truth)."""

    n: int
    device_us: int
    device_us_unwrapped: int
    host_ns: int


class ProtocolMetronome:
    """A protocol-v1 device on a real pty behind a transport model.

    Parameters
    ----------
    transport : Transport or str
        A transport, or its name (``"pty"``, ``"uart"``, ``"usb"``; see
        :func:`~visemecap.simulators.metronome_transports.make_transport`).
    ppm : float
        Device clock error (+: fast). Anything within ±10,000 ppm.
    start_us : int
        Counter value at start (``2**32 - 20e6`` wraps 20 s in).
    latency_ms : (float, float)
        FIFO line latency range each way, when ``transport`` is a name.
    baud : float
        UART rate, when ``transport`` is ``"uart"``.
    garbage_per_s, corrupt_rate : float
        Junk lines per second; fraction of replies with a wrong checksum.
    first_beat_ms : float
        Beat 0 this long after START is applied (device ms).
    link_path : str, optional
        A symlink kept pointing at the pty (a udev-style stable name).
    seed : int
        All randomness.
    """

    def __init__(
        self,
        transport: Transport | str = "pty",
        *,
        ppm: float = 150.0,
        start_us: int = 0,
        latency_ms=(0.1, 5.0),
        baud: float = 115200,
        garbage_per_s: float = 0.2,
        corrupt_rate: float = 0.02,
        first_beat_ms: float = 20.0,
        firmware: str = "proto-model-1",
        link_path: str | None = None,
        seed: int = 0,
        frames: bool = True,
        crc: bool = True,
    ):
        if isinstance(transport, str):
            transport = make_transport(transport, baud=baud, latency_ms=latency_ms, seed=seed)
        if not -10_000 <= ppm <= 10_000:
            raise ValueError(f"ppm {ppm} outside ±10,000")
        self.transport = transport
        self.ppm = float(ppm)
        self.rate = 1.0 + self.ppm * 1e-6  # device µs per host µs
        self.start_us = int(start_us)
        self.garbage_per_s, self.corrupt_rate = garbage_per_s, corrupt_rate
        self.first_beat_us = int(first_beat_ms * 1000)
        self.firmware = firmware
        self.extensions = frames  # False: a plain protocol-v1 device (no CAPS, no FRAMES)
        self.crc_capable = frames and crc  # CAPS names CRC16
        self.crc_on = False  # lines framed with CRC16 (after CRC16 ON, until HELLO)
        self.link_path = link_path
        self.rng = random.Random(seed ^ 0x5EED)
        self.truth: list[DeviceBeat] = []
        self.stats = {"lines_in": 0, "dropped_in": 0, "lines_out": 0, "corrupted": 0}
        self.stats.update(garbage=0, lost_out=0)
        self.h0_ns = 0
        self.port = ""
        self._master = self._slave = -1
        self._events: list = []
        self._seq = itertools.count()
        self._inbuf = b""
        self._running = False
        self._fps, self._anchor_us = 0, 0
        self.frame_trains: list[tuple[int, int]] = []  # (fps, anchor_us unwrapped) announced
        self._spm = 120
        self._next_n = 0
        self._base_n = 0
        self._base_us = 0
        self._beat_gen = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- the clock -------------------------------------------------------------------------
    def unwrapped_at(self, host_ns: int) -> int:
        """Unwrapped device µs at a host instant."""
        return self.start_us + int((host_ns - self.h0_ns) * self.rate // 1000)

    def host_ns_of(self, device_us_unwrapped: int) -> int:
        """Host ns at which the counter takes the value ``device_us_unwrapped``."""
        return self.h0_ns + math.ceil((device_us_unwrapped - self.start_us) * 1000 / self.rate)

    @property
    def usb_ids(self) -> tuple[int, int] | None:
        return self.transport.usb_ids

    def clock_env(self) -> dict[str, str]:
        """The environment that lets sim: cameras on external trigger in a rig of another
        process expose on this device's true pulses (``VISEMECAP_SIM_DEVICE_CLOCK``: the
        counter as a line in host time, ``h0_ns,start_us,ppm``)."""
        return {SIM_CLOCK_ENV: f"{self.h0_ns},{self.start_us},{self.ppm!r}"}

    def usb_ids_env(self) -> dict[str, str]:
        """The environment a rig in another process needs to see this pty's USB ids
        (``VISEMECAP_METRONOME_USB_IDS``); empty for a device without them."""
        if self.usb_ids is None:
            return {}
        vid, pid = self.usb_ids
        ids = f"{vid:04x}:{pid:04x}"
        paths = [self.port] + ([self.link_path] if self.link_path else [])
        return {USB_IDS_ENV: ",".join(f"{p}={ids}" for p in paths)}

    # --- lifecycle -------------------------------------------------------------------------
    def start(self) -> ProtocolMetronome:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        register_usb_ids(self.port, self.usb_ids)  # a pty has none: announce the model's
        if self.link_path:
            tmp = f"{self.link_path}.tmp{os.getpid()}"
            os.symlink(self.port, tmp)
            os.replace(tmp, self.link_path)
        self.h0_ns = time.monotonic_ns()
        if self.garbage_per_s > 0:
            self._schedule_garbage(self.h0_ns)
        self._thread = threading.Thread(target=self._serve, name="protocol-metronome", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        if self.port:
            register_usb_ids(self.port, None)
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1
        if self.link_path and os.path.islink(self.link_path):
            os.unlink(self.link_path)

    def __enter__(self) -> ProtocolMetronome:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- event loop ------------------------------------------------------------------------
    def _at(self, t_ns: int, kind: str, data) -> None:
        heapq.heappush(self._events, (t_ns, next(self._seq), kind, data))

    def _serve(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic_ns()
            while self._events and self._events[0][0] <= now:
                t, _, kind, data = heapq.heappop(self._events)
                getattr(self, "_on_" + kind)(t, data)
            wait = 0.05
            if self._events:
                wait = min(wait, max(0.0, (self._events[0][0] - time.monotonic_ns()) / 1e9))
            r, _, _ = select.select([self._master], [], [], wait)
            if r:
                try:
                    data = os.read(self._master, 4096)
                except (BlockingIOError, OSError):
                    continue
                self._received(time.monotonic_ns(), data)

    def _received(self, t_ns: int, data: bytes) -> None:
        """Bytes the host wrote (all of them before ``t_ns``): each complete line travels."""
        self._inbuf += data
        while b"\n" in self._inbuf:
            line, self._inbuf = self._inbuf.split(b"\n", 1)
            self._at(self.transport.to_device(t_ns, len(line) + 1), "line", line)
        if len(self._inbuf) > 256:  # no terminator in sight: noise
            self._inbuf = b""

    def _send(self, t_ready_ns: int, body: str, corruptible: bool = True) -> None:
        line = frame(body, self.crc_on)
        if corruptible and self.rng.random() < self.corrupt_rate:
            bad = (int(line[-3:-1], 16) ^ 0x11) & 0xFF
            line = line[:-3] + f"{bad:02X}".encode() + b"\n"  # the last two hex digits
            self.stats["corrupted"] += 1
        self._at(self.transport.to_host(t_ready_ns, len(line)), "write", line)

    def _on_write(self, t_ns: int, line: bytes) -> None:
        try:
            os.write(self._master, line)
            self.stats["lines_out"] += 1
        except (BlockingIOError, OSError):  # nobody reads the pty: the bytes are lost
            self.stats["lost_out"] += 1

    def _schedule_garbage(self, t_ns: int) -> None:
        self._at(t_ns + int(self.rng.expovariate(self.garbage_per_s) * 1e9), "garbage", None)

    def _on_garbage(self, t_ns: int, _) -> None:
        if self.rng.random() < 0.5:
            junk = bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 40)))
            junk = junk.replace(b"\n", b"") + b"\n"
        else:
            text = "".join(
                self.rng.choice("ABCDEFGHIJKLMNOPQRSTUVWXYZ 0123456789") for _ in "x" * 20
            )
            junk = frame(text)[:-3] + b"ZZ\n"  # a checksum no line can have
        self.stats["garbage"] += 1
        self._at(self.transport.to_host(t_ns, len(junk)), "write", junk)
        self._schedule_garbage(t_ns)

    # --- protocol --------------------------------------------------------------------------
    def _on_line(self, t_ns: int, raw: bytes) -> None:
        raw = raw.removesuffix(b"\r")
        if any(c < 0x20 or c > 0x7E for c in raw):
            self.stats["dropped_in"] += 1
            return
        star = raw.rfind(b"*")
        body, hh = raw[:star], raw[star + 1 :].decode()
        xor_ok = star >= 0 and len(hh) == 2 and checksum(body) == hh
        crc_ok = self.crc_capable and len(hh) == 4 and crc_ccitt_false(body) == hh
        if self.crc_on and xor_ok and body != b"HELLO":
            xor_ok = False  # only CRC16 lines once it is on, but HELLO
        if not body or star < 0 or not (xor_ok or crc_ok):
            self.stats["dropped_in"] += 1
            return
        self.stats["lines_in"] += 1
        words = body.decode().split(" ")
        word, args = words[0], words[1:]
        now_us = self.unwrapped_at(t_ns)
        if word == "TIME" and not args:
            self._send(t_ns, f"TIME {now_us % COUNTER}")
        elif word == "HELLO" and not args:
            self.crc_on = False
            self._send(t_ns, f"HELLO metronome 1 {self.firmware}")
        elif word == "CRC16" and self.crc_capable:
            if args != ["ON"]:
                self._send(t_ns, f"ERR ARG {(args or [word])[0][:40]}")
            else:
                self.crc_on = True
                self._send(t_ns, "OK CRC16 ON")
        elif word == "TEMPO":
            spm = int(args[0]) if len(args) == 1 and args[0].isdigit() else -1
            if not 30 <= spm <= 600:
                self._send(t_ns, f"ERR ARG {(args[0] if args else word)[:40]}")
                return
            if self._running:  # spacing restarts from the next beat
                self._base_us = self._beat_us(self._next_n)
                self._base_n = self._next_n
            self._spm = spm
            self._send(t_ns, f"OK TEMPO {spm}")
            if self._running:
                self._arm(t_ns)
        elif word in ("CAPS", "FRAMES") and not self.extensions:
            self._send(t_ns, f"ERR UNKNOWN {word}")
        elif word == "CAPS" and not args:
            self._send(t_ns, "CAPS FRAMES CRC16" if self.crc_capable else "CAPS FRAMES")
        elif word == "FRAMES" and len(args) <= 1:
            self._on_frames(t_ns, now_us, args)
        elif word == "START" and not args:
            self._running = True
            self._base_n, self._next_n = 0, 0
            self._base_us = now_us + self.first_beat_us
            if self._fps:
                self._base_us = self._first_pulse_from(self._base_us)
            self._send(t_ns, f"OK START {now_us % COUNTER}")
            self._arm(t_ns)
        elif word == "STOP" and not args:
            self._running = False
            self._beat_gen += 1
            self._send(t_ns, f"OK STOP {now_us % COUNTER}")
        elif word in ("TIME", "HELLO", "START", "STOP", "CAPS", "FRAMES"):
            self._send(t_ns, f"ERR ARG {args[0][:40]}")
        else:
            self._send(t_ns, f"ERR UNKNOWN {word[:40]}")

    def _on_frames(self, t_ns: int, now_us: int, args: list[str]) -> None:
        """FRAMES [fps]: pulse k at anchor + round(k * 1e6 / fps) µs, as the protocol says."""
        if args:
            fps = int(args[0]) if args[0].isdigit() and len(args[0]) <= 4 else -1
            if not 0 <= fps <= 1000:
                self._send(t_ns, f"ERR ARG {args[0][:40]}")
                return
            self._fps = fps
            if fps:
                self._anchor_us = self._beat_us(self._next_n) if self._running else now_us + 10_000
                self.frame_trains.append((fps, self._anchor_us))
        t = self._anchor_us if self._fps else now_us
        self._send(t_ns, f"OK FRAMES {self._fps} {t % COUNTER}")

    def _first_pulse_from(self, t_us: int) -> int:
        k = max(0, math.ceil((t_us - self._anchor_us) * self._fps / 1e6) - 1)
        while True:
            p = self._anchor_us + math.floor(k * 1e6 / self._fps + 0.5)
            if p >= t_us:
                return p
            k += 1

    def _beat_us(self, n: int) -> int:
        return self._base_us + round((n - self._base_n) * 60e6 / self._spm)

    def _arm(self, t_ns: int) -> None:
        """Schedule the next beat (older schedules are void)."""
        self._beat_gen += 1
        at = self.host_ns_of(self._beat_us(self._next_n))
        self._at(max(at, t_ns), "beat", self._beat_gen)

    def _on_beat(self, t_ns: int, gen: int) -> None:
        if gen != self._beat_gen or not self._running:
            return
        n, us = self._next_n, self._beat_us(self._next_n)
        self.truth.append(DeviceBeat(n, us % COUNTER, us, self.host_ns_of(us)))
        self._send(self.host_ns_of(us), f"BEAT {n} {us % COUNTER}", corruptible=False)
        self._next_n += 1
        self._arm(t_ns)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description="Serve a protocol-v1 metronome model on a pty (prints its path) until "
        "SIGINT/SIGTERM."
    )
    p.add_argument("--transport", choices=("pty", "uart", "usb"), default="pty")
    p.add_argument("--baud", type=float, default=115200, help="UART rate (uart only)")
    p.add_argument("--ppm", type=float, default=150.0, help="device clock error")
    p.add_argument("--start-us", type=int, default=0, help="counter at start")
    p.add_argument("--latency-ms", type=float, nargs=2, default=(0.1, 5.0), metavar=("LO", "HI"))
    p.add_argument("--garbage-per-s", type=float, default=0.2)
    p.add_argument("--corrupt-rate", type=float, default=0.02)
    p.add_argument("--link", help="symlink kept pointing at the pty")
    p.add_argument("--truth", help="CSV of beats written at exit: n,device_us,unwrapped,host_ns")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    dev = ProtocolMetronome(
        a.transport,
        ppm=a.ppm,
        start_us=a.start_us,
        latency_ms=tuple(a.latency_ms),
        baud=a.baud,
        garbage_per_s=a.garbage_per_s,
        corrupt_rate=a.corrupt_rate,
        link_path=a.link,
        seed=a.seed,
    )
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    with dev:
        env = dev.usb_ids_env()
        print(dev.port, *(f"{k}={v}" for k, v in env.items()), flush=True)
        done.wait()
    if a.truth:
        with open(a.truth, "w") as f:
            f.write("n,device_us,device_us_unwrapped,host_ns\n")
            for b in dev.truth:
                f.write(f"{b.n},{b.device_us},{b.device_us_unwrapped},{b.host_ns}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Virtual metronome behind a real pseudo-terminal, speaking metronome protocol v1.

The device clock is a known function of the host's ``CLOCK_MONOTONIC``::

    device_us_unwrapped(h) = start_us + floor((h - h0) * (1 + ppm * 1e-6) / 1000 / res) * res

so the truth is exact: the instant a beat's device time corresponds to, in host monotonic
ns, is the inverse of that line (:meth:`VirtualMetronome.device_to_host_ns`), and every beat
is logged with it in :attr:`VirtualMetronome.truth`. ``CLOCK_MONOTONIC`` is system-wide, so
the truth also holds for a rig running in another process.

The UART is modelled: a line spends 10 bits per byte at ``baud`` on the wire (0.7 ms for
``TIME*15``), on top of a latency jitter on both directions (uniform, default 0.1-5 ms).
Faults: a counter that starts near the 32-bit wrap, dropped and corrupted outgoing lines, raw
garbage on demand, and unplug/replug (the pty disappears; on replug the board "boots" again
with a fresh counter and ignores input during ``boot_s``, like an Arduino reset by DTR). A
stable symlink
(``link_path``) always points at the current pty, the way a udev name survives a replug.

Run ``python -m simulators.metronome --help``; it prints the pty path (or link) and serves
until SIGINT/SIGTERM; SIGUSR1 unplugs, SIGUSR2 replugs.
"""

from __future__ import annotations

import argparse
import heapq
import os
import random
import select
import signal
import sys
import threading
import time
import tty
from dataclasses import dataclass

from visemecap.atomic import atomic_symlink
from visemecap.rig.metronome.frame_trigger import MAX_FPS, FrameTrain
from visemecap.rig.metronome.protocol import (
    COUNTER_MOD,
    CRC16,
    MAX_SPM,
    MIN_SPM,
    XOR8,
    LineParser,
    encode,
    parse_uint32,
    wire_ns,
)
from visemecap.rig.metronome.transport import register_usb_ids
from visemecap.simulators.metronome_transports import FTDI_FT232R

FIRMWARE = "sim-1.0"


@dataclass(frozen=True)
class TruthBeat:
    """A beat as the device produced it, with the host instant its device time maps to."""

    n: int
    device_us: int
    device_us_unwrapped: int
    host_ns: int
    epoch: int


class VirtualMetronome:
    """A protocol-v1 metronome on a pty, served by a background thread.

    Parameters
    ----------
    ppm : float
        Device clock error (positive: the device counter runs fast).
    jitter_ms : (float, float)
        Uniform one-way latency range added to every line in each direction, ms.
    start_us : int
        Counter value at power-up (use ``2**32 - k`` to wrap ``k`` µs in).
    resolution_us : int
        Counter resolution (Arduino ``micros()``: 4 µs).
    drop_rate, corrupt_rate : float
        Probability that an outgoing line is lost / has one byte altered.
    boot_s : float
        After power-up and replug, input is ignored for this long.
    link_path : str or None
        Symlink kept pointing at the current pty slave.
    seed : int
        Random seed for jitter and faults.
    baud : int or None
        Model the UART: a line takes 10 bits per byte at this rate on the wire, in both
        directions (None: bytes move instantly, as on a bare pty).
    crc : bool
        Announce the ``CRC16`` line check (False: a device with FRAMES only, XOR8 lines).
    """

    def __init__(
        self,
        ppm: float = 0.0,
        jitter_ms: tuple[float, float] = (0.1, 5.0),
        start_us: int = 0,
        resolution_us: int = 4,
        drop_rate: float = 0.0,
        corrupt_rate: float = 0.0,
        boot_s: float = 0.0,
        link_path: str | None = None,
        seed: int = 0,
        baud: int | None = 115200,
        crc: bool = True,
    ):
        self.ppm = ppm
        self.jitter_ns = (int(jitter_ms[0] * 1e6), int(jitter_ms[1] * 1e6))
        self.start_us, self.resolution_us = start_us, resolution_us
        self.drop_rate, self.corrupt_rate = drop_rate, corrupt_rate
        self.boot_s, self.link_path = boot_s, link_path
        self.baud = baud
        self.crc_capable = crc
        self.rng = random.Random(seed)
        self.truth: list[TruthBeat] = []
        self.received: list[str] = []  # good command lines, for tests
        self.sent_lines = self.dropped_lines = self.corrupted_lines = 0
        self.epoch = -1
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._out: list[tuple[int, int, bytes]] = []  # heap (due_ns, seq, data)
        self._in: list[tuple[int, int, object]] = []  # heap (due_ns, seq, message)
        self._seq = 0
        self._last_out_due = 0
        self._last_in_due = 0
        self._power_up()

    # --- clock -----------------------------------------------------------------------
    def _power_up(self) -> None:
        self.epoch += 1
        self.h0 = time.monotonic_ns()
        self.booted_ns = self.h0 + int(self.boot_s * 1e9)
        self.tempo_spm = 60
        self.running = False
        self.beat_n = 0
        self.next_beat_us = 0
        self.frames: FrameTrain | None = None  # the frame trigger, on the unwrapped counter
        self._parser = LineParser()
        #: the check of the lines it sends, and the only one it accepts once CRC16 is on
        #: (but for an XOR8 HELLO, which returns it to XOR8)
        self.check = XOR8
        self.weak_lines = 0  # XOR8 lines dropped while CRC16 was on

    @property
    def parser_stats(self):
        """Counts of the command lines the device received since power-up."""
        return self._parser.stats

    def device_us_unwrapped(self, host_ns: int) -> int:
        """The device counter (unwrapped µs) at a host monotonic instant."""
        ticks = (host_ns - self.h0) * (1.0 + self.ppm * 1e-6) / 1000.0
        r = self.resolution_us
        return self.start_us + int(ticks // r) * r

    def device_to_host_ns(self, device_us_unwrapped: int) -> int:
        """Exact inverse of the clock line: the host instant of a device reading (ns)."""
        return self.h0 + round(
            (device_us_unwrapped - self.start_us) * 1000.0 / (1.0 + self.ppm * 1e-6)
        )

    def trigger_schedule(self) -> tuple[int, int, int, float] | None:
        """The frame trigger's truth, or None when it is off: ``(fps, anchor_us, anchor_ns,
        ns_per_us)``, pulse k rising at host ``anchor_ns + round((pulse_us(k) - anchor_us) *
        ns_per_us)`` (what a sim camera on external trigger exposes on)."""
        f = self.frames
        if f is None:
            return None
        return (
            f.fps,
            f.anchor_us,
            self.device_to_host_ns(f.anchor_us),
            1000.0 / (1 + self.ppm * 1e-6),
        )

    # --- pty lifecycle -----------------------------------------------------------------
    def beat_host_times(self, recent: int = 4) -> list[int]:
        """True host times (ns) of the last ``recent`` beats and of the next one due: where
        the device's click and LED flash are (a virtual microphone clicks on them)."""
        times = [b.host_ns for b in self.truth[-recent:]]
        if self.running:
            times.append(self.device_to_host_ns(self.next_beat_us))
        return times

    @property
    def pty_path(self) -> str:
        assert self._slave is not None, "not plugged in"
        return os.ttyname(self._slave)

    @property
    def port(self) -> str:
        """What a host should open: the link path if any, else the current pty."""
        return self.link_path or self.pty_path

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline, like a real UART
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        # a UART model says it is behind a USB bridge, for the rig's transport = "auto"
        register_usb_ids(os.ttyname(slave), FTDI_FT232R if self.baud else None)
        if self.link_path:
            atomic_symlink(os.ttyname(slave), self.link_path)

    def _close_pty(self) -> None:
        if self._slave is not None:
            register_usb_ids(os.ttyname(self._slave), None)
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None
        if self.link_path and os.path.lexists(self.link_path):
            os.unlink(self.link_path)

    def start(self) -> VirtualMetronome:
        with self._lock:
            self._open_pty()
        self._thread = threading.Thread(target=self._run, name="virtual-metronome", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(timeout=2)
        with self._lock:
            self._close_pty()

    def __enter__(self) -> VirtualMetronome:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def unplug(self) -> None:
        """Pull the cable: the pty goes away and pending lines are lost."""
        with self._lock:
            self._close_pty()
            self._out.clear()
            self._in.clear()
            self.running = False

    def replug(self) -> None:
        """Plug back in: a new pty, the board boots with a fresh counter."""
        with self._lock:
            self._power_up()
            self._open_pty()

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def inject_line(self, body: str) -> None:
        """Write a well-framed line now, with the check the device uses (a forger that knows
        the framing: a stray beat, a wrong beat number)."""
        self.inject_garbage(encode(body, self.check))

    def inject_garbage(self, data: bytes) -> None:
        """Write raw bytes onto the line now (noise, a foreign device, a half line)."""
        with self._lock:
            if self._master is not None:
                self._write(data)

    # --- event loop --------------------------------------------------------------------
    def _jitter(self) -> int:
        return self.rng.randint(*self.jitter_ns)

    def _wire_ns(self, line: bytes) -> int:
        return 0 if not self.baud else wire_ns(len(line), self.baud)

    def _send(self, body: str, not_before_ns: int) -> None:
        # A serial line is FIFO: a line can not overtake the one before it; its last byte
        # leaves the wire its transmission time after it started.
        line = encode(body, self.check)
        due = max(not_before_ns + self._jitter(), self._last_out_due) + self._wire_ns(line)
        self._last_out_due = due
        self._seq += 1
        heapq.heappush(self._out, (due, self._seq, line))

    def _write(self, data: bytes) -> None:
        try:
            os.write(self._master, data)
        except BlockingIOError:
            self.dropped_lines += 1  # host not reading: the UART overflows
        except OSError:
            pass

    def _handle(self, msg, now: int) -> None:
        word, args = msg.word, msg.args
        if self.check is CRC16 and msg.check is not CRC16 and (word, args) != ("HELLO", ()):
            self.weak_lines += 1
            return
        self.received.append(msg.body)
        dev = self.device_us_unwrapped(now)
        if word == "HELLO":
            self.check = XOR8
            self._send(f"HELLO metronome 1 {FIRMWARE}", now)
        elif word == "CAPS":
            caps = "CAPS FRAMES CRC16" if self.crc_capable else "CAPS FRAMES"
            self._send(caps if not args else f"ERR ARG {args[0][:40]}", now)
        elif word == "CRC16" and self.crc_capable:
            if args != ("ON",):
                self._send(f"ERR ARG {(args or ('CRC16',))[0][:40]}", now)
            else:
                self.check = CRC16  # the reply is the first CRC16 line
                self._send("OK CRC16 ON", now)
        elif word == "FRAMES":
            self._frames(args, dev, now)
        elif word == "TIME":
            self._send(f"TIME {dev % COUNTER_MOD}", now)
        elif word == "TEMPO":
            spm = parse_uint32(args[0]) if len(args) == 1 else None
            if spm is None or not MIN_SPM <= spm <= MAX_SPM:
                self._send(f"ERR ARG {args[0] if args else 'TEMPO'}"[:40], now)
            else:
                self.tempo_spm = spm
                self._send(f"OK TEMPO {spm}", now)
        elif word == "START":
            if self.frames is not None:  # genlock: beat 0 on a pulse
                f = self.frames
                dev = int(f.pulse_us(max(0, int(f.nearest(dev)) + 1)))
            self.running, self.beat_n, self.next_beat_us = True, 0, dev
            self._send(f"OK START {dev % COUNTER_MOD}", now)
        elif word == "STOP":
            self.running = False
            self._send(f"OK STOP {dev % COUNTER_MOD}", now)
        else:
            self._send(f"ERR UNKNOWN {word[:40]}", now)

    def _frames(self, args: tuple[str, ...], dev: int, now: int) -> None:
        """``FRAMES [fps]``: set (anchored on the next beat while running, else 50 ms ahead)
        or report the frame trigger; 0 stops it."""
        fps = parse_uint32(args[0]) if len(args) == 1 else None
        if args and (fps is None or fps > MAX_FPS):
            self._send(f"ERR ARG {args[0][:40]}", now)
            return
        if fps is not None:
            anchor = self.next_beat_us if self.running else dev + 50_000
            self.frames = FrameTrain(fps, anchor) if fps else None
        f = self.frames
        t = dev if f is None else f.anchor_us
        self._send(f"OK FRAMES {0 if f is None else f.fps} {t % COUNTER_MOD}", now)

    def _due_beats(self, now: int) -> None:
        while self.running:
            due = self.device_to_host_ns(self.next_beat_us)
            if due > now:
                return
            d = self.next_beat_us
            self.truth.append(TruthBeat(self.beat_n, d % COUNTER_MOD, d, due, self.epoch))
            self._send(f"BEAT {self.beat_n} {d % COUNTER_MOD}", due)
            self.beat_n += 1
            self.next_beat_us = d + round(60e6 / self.tempo_spm)

    def _next_wakeup(self, now: int) -> float:
        due = [now + 50_000_000]
        if self._out:
            due.append(self._out[0][0])
        if self._in:
            due.append(self._in[0][0])
        if self.running:
            due.append(self.device_to_host_ns(self.next_beat_us))
        return max(0.0, (min(due) - now) / 1e9)

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                master = self._master
                timeout = self._next_wakeup(time.monotonic_ns())
            if master is None:
                time.sleep(min(timeout, 0.01))
                continue
            try:
                ready, _, _ = select.select([master], [], [], min(timeout, 0.05))
            except (OSError, ValueError):
                continue
            with self._lock:
                if self._master != master:
                    continue
                now = time.monotonic_ns()
                if ready:
                    try:
                        data = os.read(master, 4096)
                    except (BlockingIOError, OSError):
                        data = b""
                    if data and now >= self.booted_ns:
                        for msg in self._parser.feed(data):
                            # the device has the command once its last byte came off the wire
                            # first in, first out like the line itself: a line read with
                            # others (a stalled thread) never overtakes the one before it
                            wire = self._wire_ns(encode(msg.body, msg.check or XOR8))
                            due = max(now + self._jitter(), self._last_in_due) + wire
                            self._last_in_due = due
                            self._seq += 1
                            heapq.heappush(self._in, (due, self._seq, msg))
                now = time.monotonic_ns()
                while self._in and self._in[0][0] <= now:
                    self._handle(heapq.heappop(self._in)[2], time.monotonic_ns())
                self._due_beats(now)
                while self._out and self._out[0][0] <= now:
                    _, _, line = heapq.heappop(self._out)
                    r = self.rng.random()
                    if r < self.drop_rate:
                        self.dropped_lines += 1
                        continue
                    if r < self.drop_rate + self.corrupt_rate:
                        i = self.rng.randrange(len(line) - 1)
                        line = line[:i] + bytes([line[i] ^ 0x01]) + line[i + 1 :]
                        self.corrupted_lines += 1
                    self._write(line)
                    self.sent_lines += 1


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m simulators.metronome",
        description="Virtual metronome (protocol v1) on a pseudo-terminal. "
        "Prints the path to open, serves until SIGINT/SIGTERM. "
        "SIGUSR1 unplugs, SIGUSR2 replugs.",
    )
    p.add_argument("--ppm", type=float, default=0.0, help="device clock error, ppm (default 0)")
    p.add_argument(
        "--jitter-ms",
        type=float,
        nargs=2,
        default=(0.1, 5.0),
        metavar=("MIN", "MAX"),
        help="one-way latency range, ms (default 0.1 5)",
    )
    p.add_argument(
        "--start-us",
        type=int,
        default=0,
        help="counter at power-up; e.g. 4294000000 wraps after ~1 s",
    )
    p.add_argument("--drop", type=float, default=0.0, help="probability an outgoing line is lost")
    p.add_argument("--corrupt", type=float, default=0.0, help="probability a line is corrupted")
    p.add_argument(
        "--boot-s", type=float, default=0.0, help="input ignored this long after power-up"
    )
    p.add_argument("--link", help="keep a symlink at this path pointing at the current pty")
    p.add_argument(
        "--truth", help="append 'epoch,n,device_us,device_us_unwrapped,host_ns' per beat"
    )
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    sim = VirtualMetronome(
        ppm=a.ppm,
        jitter_ms=tuple(a.jitter_ms),
        start_us=a.start_us,
        drop_rate=a.drop,
        corrupt_rate=a.corrupt,
        boot_s=a.boot_s,
        link_path=a.link,
        seed=a.seed,
    ).start()
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: sim.unplug())
    signal.signal(signal.SIGUSR2, lambda *_: sim.replug())
    print(sim.port, flush=True)
    written = 0
    try:
        while not stop.wait(0.2):
            if a.truth and len(sim.truth) > written:
                with open(a.truth, "a") as f:
                    for b in sim.truth[written:]:
                        f.write(
                            f"{b.epoch},{b.n},{b.device_us},{b.device_us_unwrapped},{b.host_ns}\n"
                        )
                written = len(sim.truth)
    finally:
        sim.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

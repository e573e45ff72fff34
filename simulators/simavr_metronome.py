"""The real metronome firmware on a simulated ATmega328P (simavr), behind a real pty.

:func:`simavr_metronome` builds the firmware and the harness if needed
(``rig/firmware/metronome``, ``make BUILD=... START_US=... all harness``), starts the harness,
yields a :class:`SimavrMetronome` whose :attr:`~SimavrMetronome.pty_path` a rig opens like
any serial port, and stops the harness on exit. The harness records every edge of the LED,
trigger and click pins with its CPU cycle; this module turns cycles into the device's own
microsecond counter, so each beat's truth is the LED's rising edge in device µs, plus the host
``CLOCK_MONOTONIC`` ns at which the paced simulation produced it.

Device time of a cycle: Timer1 runs at F_CPU/8 from its start, and the counter reads
``START_US + 32768`` at its first overflow (cycle ``c1``, logged by the harness), so::

    device_us(c) = START_US + 32768 + (c - c1) / 16        (unwrapped, float µs)

The firmware's counter is the integer part modulo 2**32.

Example::

    from visemecap.simulators.simavr_metronome import simavr_metronome
    with simavr_metronome(start_us=2**32 - 5_000_000) as sim:
        link = MetronomeLink(sim.pty_path); ...
        onsets = sim.led_onsets()          # list[TruthBeat]
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import visemecap.rig
from visemecap.errors import DeviceError
from visemecap.rig.metronome.transport import USB_IDS_ENV, register_usb_ids

#: What an Uno's USB-serial bridge (ATmega16U2) reports; the simulated chip's pty announces it
#: so that a rig's ``transport = "auto"`` treats it as the Uno it is (UART at 117,647 baud).
UNO_USB_IDS = (0x2341, 0x0043)

FIRMWARE_DIR = Path(visemecap.rig.__file__).resolve().parent / "firmware" / "metronome"
F_CPU = 16_000_000
CYCLES_PER_US = F_CPU // 1_000_000
TIMER1_PERIOD_US = 32768  # 65536 ticks of 0.5 µs
COUNTER_MOD = 1 << 32
PINS = ("LED", "TRIGGER", "CLICK")
#: An output-compare pin changes one timer clock (0.5 µs) after the counter value it matches.
EDGE_LAG_US = 0.5

#: Debian packages the firmware build and the harness need (what .ci/run installs).
DEBIAN_PACKAGES = ("gcc-avr", "avr-libc", "simavr", "libsimavr-dev", "libelf-dev")


def pulse_errors(rise_us: np.ndarray, train) -> tuple[np.ndarray, np.ndarray]:
    """Each rising trigger edge against a frame train's schedule.

    Parameters
    ----------
    rise_us : (n,) float
        Rising edges, unwrapped device µs (:meth:`SimavrMetronome.trigger_edges`).
    train : FrameTrain
        The schedule the device announced (``rig.metronome.frame_trigger``).

    Returns
    -------
    k : (n,) int64
        The pulse each edge belongs to (the nearest).
    error_us : (n,) float
        Edge minus scheduled time minus the compare unit's half-tick (0.5 µs): the jitter.
    """
    k = train.nearest(rise_us - EDGE_LAG_US)
    return k, rise_us - EDGE_LAG_US - train.pulse_us(k)


def toolchain_missing() -> str | None:
    """What is missing to build the firmware and the harness, or None when all is there."""
    missing = [
        tool
        for tool in ("avr-gcc", "avr-objcopy", "avr-size", "make", "cc")
        if shutil.which(tool) is None
    ]
    for path, what in (
        ("/usr/lib/avr/include/avr/io.h", "avr-libc"),
        ("/usr/include/simavr/sim_avr.h", "libsimavr-dev"),
        ("/usr/include/libelf.h", "libelf-dev"),
    ):
        if not os.path.exists(path):
            missing.append(what)
    if not missing:
        return None
    return (
        f"AVR toolchain/simavr missing ({', '.join(missing)}): "
        f"apt-get install {' '.join(DEBIAN_PACKAGES)}"
    )


@dataclass(frozen=True)
class Build:
    """A firmware build and the harness, from :func:`build`."""

    elf: Path
    hex: Path
    harness: Path
    start_us: int
    size_lines: tuple[str, ...]  # avr-size's "Program:" and "Data:" lines


def build(build_dir: str | os.PathLike | None = None, start_us: int = 0) -> Build:
    """Build (or bring up to date) the firmware with ``START_US`` and the harness.

    Parameters
    ----------
    build_dir : path, optional
        Where the objects go; default ``rig/firmware/metronome/build/start-<start_us>``.
    start_us : int
        Device counter at reset, 0 <= start_us < 2**32.

    Raises
    ------
    DeviceError
        When the toolchain is missing or the build fails (with make's output).
    """
    if not 0 <= start_us < COUNTER_MOD:
        raise ValueError(f"start_us must be a 32-bit counter value, got {start_us}")
    reason = toolchain_missing()
    if reason:
        raise DeviceError(reason)
    out = Path(build_dir) if build_dir else FIRMWARE_DIR / "build" / f"start-{start_us}"
    cmd = [
        "make",
        "-C",
        str(FIRMWARE_DIR),
        f"BUILD={out.resolve()}",
        f"START_US={start_us}",
        "all",
        "harness",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise DeviceError(f"firmware build failed ({' '.join(cmd)}):\n{proc.stdout}{proc.stderr}")
    sizes = tuple(
        line for line in proc.stdout.splitlines() if line.startswith(("Program:", "Data:"))
    )
    return Build(
        out / "metronome.elf", out / "metronome.hex", out / "simavr-harness", start_us, sizes
    )


@dataclass(frozen=True)
class PinEdge:
    """One pin edge: which pin, new level, CPU cycle, device µs (unwrapped), host ns seen."""

    pin: str
    level: int
    cycle: int
    device_us: float
    host_ns: int


@dataclass(frozen=True)
class TruthBeat:
    """A beat as the chip produced it: the LED's rising edge.

    ``device_us`` is the unwrapped device time of the edge (float µs; the output-compare
    hardware raises the pin half a timer tick after the counter value the firmware reports),
    ``device_us_unwrapped`` / ``device_us_raw`` the counter reading it corresponds to
    (unwrapped from the counter at reset / mod 2**32), ``host_ns`` the host monotonic ns at
    which the paced harness saw the edge, ``due_ns`` the instant the pacing assigned to that
    cycle (``host_ns - due_ns`` is how late the simulation ran; -1 when unpaced).
    """

    device_us: float
    device_us_unwrapped: int
    host_ns: int
    due_ns: int

    @property
    def device_us_raw(self) -> int:
        return self.device_us_unwrapped % COUNTER_MOD


class SimavrMetronome:
    """A running harness (use :func:`simavr_metronome`)."""

    def __init__(
        self,
        proc: subprocess.Popen,
        pty_path: str,
        log_path: Path,
        start_us: int,
        speed: float | None,
        ppm: float,
    ):
        self.proc, self.pty_path, self.log_path = proc, pty_path, log_path
        self.start_us, self.speed, self.ppm = start_us, speed, ppm
        self.start_ns: int | None = None
        self.ovf_cycle: int | None = None
        self.end: tuple[int, int] | None = None
        self.bytes_lost: int | None = None
        #: The firmware's own counters, read from its RAM when the harness stops: every
        #: received line in one of good, bad_checksum, missing_checksum, too_long, not_ascii,
        #: empty, weak_checksum; plus rx_overruns and beats_missed. None until stopped.
        self.device_stats: dict[str, int] | None = None
        self._edges: list[PinEdge] = []
        self._pending: list[tuple[str, int, int, int]] = []
        self._offset = 0
        self._partial = b""

    usb_ids = UNO_USB_IDS

    def usb_ids_env(self) -> dict[str, str]:
        """The environment a rig in another process needs to see the Uno's USB ids."""
        return {USB_IDS_ENV: f"{self.pty_path}=2341:0043"}

    # --- log -----------------------------------------------------------------------------
    def _read_log(self) -> None:
        try:
            with open(self.log_path, "rb") as f:
                f.seek(self._offset)
                data = f.read()
        except FileNotFoundError:  # stopped and cleaned up: everything was read at stop()
            return
        self._offset += len(data)
        data = self._partial + data
        lines = data.split(b"\n")
        self._partial = lines.pop()
        for raw in lines:
            parts = raw.decode("ascii", "replace").split()
            if not parts:
                continue
            if parts[0] == "#":
                fields = dict(p.split("=", 1) for p in parts if "=" in p)
                self.start_ns = int(fields["start_ns"])
            elif parts[0] == "T1OVF":
                self.ovf_cycle = int(parts[1])
            elif parts[0] == "E":
                self._pending.append((parts[1], int(parts[2]), int(parts[3]), int(parts[4])))
            elif parts[0] == "STATS":
                self.device_stats = {k: int(v) for k, v in (p.split("=") for p in parts[1:])}
            elif parts[0] == "END":
                self.end = (int(parts[1]), int(parts[2]))
                self.bytes_lost = int(parts[3].split("=")[1]) if len(parts) > 3 else None
        if self._pending and self.ovf_cycle is not None:
            for pin, level, cycle, host_ns in self._pending:
                self._edges.append(PinEdge(pin, level, cycle, self.device_us(cycle), host_ns))
            self._pending.clear()

    def device_us(self, cycle: int) -> float:
        """Unwrapped device µs at a CPU cycle (needs the first Timer1 overflow logged)."""
        if self.ovf_cycle is None:
            raise DeviceError("the harness has not logged Timer1's first overflow yet")
        return self.start_us + TIMER1_PERIOD_US + (cycle - self.ovf_cycle) / CYCLES_PER_US

    def due_ns(self, cycle: int) -> int:
        """Host monotonic ns the pacing assigns to a cycle (-1 when unpaced)."""
        if self.speed is None:
            return -1
        return int(self.start_ns + cycle * 1e9 / (F_CPU * (1 + self.ppm * 1e-6) * self.speed))

    def edges(self, pin: str | None = None) -> list[PinEdge]:
        """Every edge logged so far (of one pin when ``pin`` is given), in order; after the
        context has exited, every edge of the run."""
        self._read_log()
        return [e for e in self._edges if pin is None or e.pin == pin]

    def led_onsets(self) -> list[TruthBeat]:
        """The truth per beat so far: every rising edge of the LED."""
        return [
            TruthBeat(e.device_us, int(round(e.device_us - 0.5)), e.host_ns, self.due_ns(e.cycle))
            for e in self.edges("LED")
            if e.level == 1
        ]

    def trigger_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Rising and falling edges of the TRIGGER pin, unwrapped device µs: two (n,) arrays."""
        trig = self.edges("TRIGGER")
        rise = np.array([e.device_us for e in trig if e.level == 1], dtype=np.float64)
        fall = np.array([e.device_us for e in trig if e.level == 0], dtype=np.float64)
        return rise, fall

    @property
    def truth(self) -> list[TruthBeat]:
        """Same as :meth:`led_onsets` (what ``benchmarks/metronome_sync.py`` reads)."""
        return self.led_onsets()

    def wait_for_edges(self, pin: str, level: int, count: int, timeout_s: float) -> list[PinEdge]:
        """Wait until ``count`` edges of ``pin`` to ``level`` are logged; returns them."""
        deadline = time.monotonic() + timeout_s
        while True:
            got = [e for e in self.edges(pin) if e.level == level]
            if len(got) >= count or time.monotonic() > deadline:
                return got
            self.check_alive()
            time.sleep(0.02)

    def check_alive(self) -> None:
        if self.proc.poll() is not None:
            raise DeviceError(
                f"simavr harness exited with {self.proc.returncode}; see {self.log_path.parent}"
            )

    def stop(self) -> None:
        """Stop the harness (SIGTERM, then SIGKILL) and read the rest of its log."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._read_log()


@contextlib.contextmanager
def simavr_metronome(
    start_us: int = 0,
    *,
    speed: float | None = 1.0,
    ppm: float = 0.0,
    realtime_priority: bool = True,
    build_dir: str | os.PathLike | None = None,
    workdir: str | os.PathLike | None = None,
    timeout_s: float = 10.0,
) -> Iterator[SimavrMetronome]:
    """Build if needed, run the firmware in the simavr harness, yield it, clean up.

    Parameters
    ----------
    start_us : int
        Device counter at reset (``2**32 - k``: it wraps ``k`` µs after reset).
    speed : float or None
        Pace the simulation to ``speed`` times the wall clock; 1.0 (real time) for any
        host-time check. None runs unpaced, as fast as simavr can (an idle chip runs hundreds
        of times faster than real time), which is fine for device-time checks; a speed of
        e.g. 10 keeps a serial conversation in step while saving wall time.
    ppm : float
        Simulated crystal error against the host clock (positive: the device runs fast).
    realtime_priority : bool
        Ask for SCHED_FIFO when paced, so a loaded host does not delay the simulation by
        milliseconds (silently ignored without the privilege; see the harness output).
    build_dir : path, optional
        Firmware build folder (see :func:`build`).
    workdir : path, optional
        Where the harness log and output go; a temporary folder (removed on exit) by default.
    timeout_s : float
        How long to wait for the harness to report its pty.
    """
    fw = build(build_dir, start_us)
    own_dir = workdir is None
    work = Path(tempfile.mkdtemp(prefix="simavr-metronome-") if own_dir else workdir)
    work.mkdir(parents=True, exist_ok=True)
    log_path, out_path = work / "edges.log", work / "harness.out"
    cmd = [str(fw.harness), "--log", str(log_path), "--ppm", repr(float(ppm))]
    if speed is None:
        cmd.append("--no-pace")
    else:
        cmd += ["--speed", repr(float(speed))]
        if realtime_priority:
            cmd.append("--rt")
    cmd.append(str(fw.elf))
    with open(out_path, "wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
    sim = None
    try:
        deadline = time.monotonic() + timeout_s
        pty = None
        while pty is None:
            text = out_path.read_text(errors="replace")
            pty = next(
                (
                    line.split(None, 1)[1].strip()
                    for line in text.splitlines()
                    if line.startswith("PTY ")
                ),
                None,
            )
            if pty is None and (proc.poll() is not None or time.monotonic() > deadline):
                raise DeviceError(
                    f"simavr harness did not start (exit status {proc.poll()}; "
                    f"{' '.join(cmd)}):\n{text}"
                )
            time.sleep(0.01)
        if proc.poll() is not None:
            raise DeviceError(
                f"simavr harness exited with status {proc.returncode} right "
                f"after start ({' '.join(cmd)}):\n{out_path.read_text(errors='replace')}"
            )
        sim = SimavrMetronome(proc, pty, log_path, start_us, speed, ppm)
        register_usb_ids(pty, UNO_USB_IDS)
        yield sim
    finally:
        if sim is not None:
            register_usb_ids(sim.pty_path, None)
            sim.stop()
        elif proc.poll() is None:
            proc.kill()
            proc.wait()
        if own_dir:
            shutil.rmtree(work, ignore_errors=True)

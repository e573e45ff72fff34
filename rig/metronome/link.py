"""The rig's side of metronome protocol v1, over pyserial.

API (stable; the firmware tests use it)::

    from visemecap.rig.metronome.link import MetronomeLink, Beat
    link = MetronomeLink("/dev/ttyACM0")      # any pyserial URL or port: loop://, a pty path, ...
                              # transport="auto" (USB ids) | "uart" | "usb": the wire time
    info = link.open()        # opens the port, waits for HELLO (retries: opening resets an
                              # Arduino), takes a burst of TIME round trips -> HelloInfo
    link.hello()              # -> HelloInfo(protocol=1, firmware="...")
    link.set_tempo(120)       # -> 120   (DeviceError on ERR ARG)
    link.start()              # -> device t_us of START; beats follow
    link.stop()               # -> device t_us of STOP
    link.time_roundtrip()     # -> SyncSample(host_send_ns, host_recv_ns, device_us,
                              #    device_us_unwrapped, wire_out_ns, wire_in_ns); refits link.clock
    link.capabilities         # extensions the device announced after HELLO (CAPS), e.g.
                              #    {"FRAMES"}; empty for a plain protocol-v1 device
    link.set_frames(300)      # -> FrameTrain(fps, anchor_us): the frame trigger (genlock)
    link.close()

Beats arrive on the reader thread; get them with ``on_beat=callable(Beat)`` and/or
``beat_queue=queue.Queue(maxsize)`` (a full queue drops the beat and counts it in
``link.beats_dropped``). A :class:`Beat` is ``(n, device_us, device_us_unwrapped, host_ns)``
plus ``index`` (monotonic over reconnects), ``recv_ns``, ``bound_ns``, ``run`` and
``missing``; ``host_ns`` is the beat's device instant mapped through the clock fit current
when the beat arrived (-1 if no fit yet). Only beats whose numbers fit the running sequence
arrive (:mod:`.beat_sequence`: a skipped number is a gap, a repeated, backwards or off-tempo
one is rejected and counted in ``link.stats``). A device that announces ``CRC16`` is switched
to CRC-16 framed lines after ``CAPS`` (``link.check``).

While open, a sync thread sends TIME every ``sync_interval_s`` (refitting ``link.clock``,
reporting each sample to ``on_sync``). If the port fails (unplug), the link records a
:class:`Gap`, reports ``metronome-unplugged`` to ``on_event(kind, host_ns, message)``, reopens
the same port until it is back, handshakes, resets the clock map and starts a new counter
epoch if the device counter no longer follows the old map (the board rebooted:
``metronome-reset``), and, if it had been started, restores the tempo and restarts it
(``metronome-reconnected``).
Every command raises :class:`visemecap.errors.DeviceError` on a timeout, ``ERR`` or a lost port.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial

from visemecap.errors import DeviceError
from visemecap.rig.metronome.beat_sequence import BeatSequence
from visemecap.rig.metronome.clock import ClockMap, SyncSample
from visemecap.rig.metronome.frame_trigger import MAX_FPS, FrameTrain
from visemecap.rig.metronome.protocol import (
    ANY_CHECK,
    COUNTER_MOD,
    CRC16,
    MAX_SPM,
    MIN_SPM,
    PROTOCOL_VERSION,
    XOR8,
    Check,
    LineParser,
    Message,
    Unwrapper,
    encode,
    parse_uint32,
)
from visemecap.rig.metronome.transport import LinkTransport, resolve_transport

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Beat:
    """One accepted metronome beat: the device's beat number ``n`` (from 0 at each START),
    the device counter (raw and unwrapped, µs), mapped host monotonic ns, a link-wide running
    count of accepted beats (``index``), the host receive instant (ns), the clock map's error
    bound at the beat (ns, inf without a bounded fit), the START it follows (``run``, 1 for
    the first) and how many beat numbers were skipped just before it (``missing``)."""

    n: int
    device_us: int
    device_us_unwrapped: int
    host_ns: int
    index: int = 0
    recv_ns: int = 0
    bound_ns: float = float("inf")
    run: int = 0
    missing: int = 0


class ReplyTimeout(DeviceError):
    """A command got no reply in time (a line lost to noise, or a silent device)."""


class TransportMismatch(DeviceError):
    """The configured transport contradicts the round trips (see ``metronome.transport``)."""


@dataclass(frozen=True)
class HelloInfo:
    protocol: int
    firmware: str


@dataclass
class Gap:
    """A time the device was unreachable: host monotonic ns; ``end_ns`` None while still gone."""

    start_ns: int
    end_ns: int | None = None


@dataclass
class LinkStats:
    malformed: int = 0  # checksummed lines that do not parse as protocol v1
    timeouts: int = 0  # commands without a reply
    rejected_samples: int = 0  # TIME readings inconsistent with a locked clock map
    beats: int = 0  # beats accepted
    reconnects: int = 0
    #: beats rejected by their numbers (beat_sequence.REJECT_REASONS), and numbers skipped
    beats_rejected: dict[str, int] | None = None
    beats_missing: int = 0

    def beat_counts(self) -> dict[str, int]:
        """``beats``, ``beats_missing`` and ``rejected_<reason>`` for every reason."""
        out = {"beats": self.beats, "beats_missing": self.beats_missing}
        out |= {f"rejected_{k}": v for k, v in (self.beats_rejected or {}).items()}
        return out


class MetronomeLink:
    """Protocol-v1 metronome over a pyserial port (see the module docstring for the API).

    Parameters
    ----------
    port : str
        pyserial URL or device path.
    on_beat, beat_queue, on_event, on_sync :
        Where beats, link events and TIME samples go (all optional).
    hello_timeout_s : float
        How long :meth:`open` and a reconnect keep retrying HELLO.
    reply_timeout_s : float
        Per-command reply timeout.
    sync_interval_s : float
        TIME round-trip period while open (0: no TIME traffic; reconnects still run).
    reconnect : bool
        Reopen the port after it fails.
    clock : ClockMap, optional
        The clock map to refit (a default one is made).
    transport : "auto", "uart" or "usb"
        What carries the bytes (``rig.metronome.transport``): behind a UART each TIME round
        trip is narrowed by its bytes' wire time at the UART's real rate; ``auto`` decides
        from the port's USB ids. A round trip shorter than the assumed wire time is
        impossible: ``auto`` then drops the wire (event ``metronome-transport``), ``uart``
        refuses with :class:`TransportMismatch`.
    baudrate : int
        The port's nominal rate (and, with ``transport="uart"``, the UART's real rate).
    usb_ids : (int, int), optional
        The device's USB vendor/product ids when known (else looked up for ``auto``).
    wire_time : bool
        False forces no wire (the same as ``transport="usb"``).
    acquire_interval_s : float
        TIME period while the clock map is not locked (a faster start).
    use_crc : bool
        Switch a device that announces ``CRC16`` (``CAPS``) to CRC-16 framed lines.
    """

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 115200,
        on_beat: Callable[[Beat], None] | None = None,
        beat_queue: queue.Queue[Beat] | None = None,
        on_event: Callable[[str, int, str], None] | None = None,
        on_sync: Callable[[SyncSample], None] | None = None,
        hello_timeout_s: float = 5.0,
        reply_timeout_s: float = 0.5,
        sync_interval_s: float = 0.2,
        burst: int = 12,
        reconnect: bool = True,
        clock: ClockMap | None = None,
        transport: str = "auto",
        usb_ids: tuple[int, int] | None = None,
        wire_time: bool = True,
        acquire_interval_s: float = 0.02,
        use_crc: bool = True,
    ):
        self.port_url, self.baudrate = port, baudrate
        self.on_beat, self.beat_queue, self.on_event, self.on_sync = (
            on_beat,
            beat_queue,
            on_event,
            on_sync,
        )
        self.hello_timeout_s, self.reply_timeout_s = hello_timeout_s, reply_timeout_s
        self.sync_interval_s, self.burst, self.reconnect = sync_interval_s, burst, reconnect
        self.clock = clock or ClockMap()
        self.transport_setting = transport if wire_time else "usb"
        self.usb_ids = usb_ids
        # resolved when the port opens (a USB device's ids are looked up then)
        self.transport = LinkTransport("pty", None, self.transport_setting, "not opened yet")
        self.acquire_interval_s = acquire_interval_s
        self.problem: str | None = None  # a fatal contradiction (the link never locks then)
        self.parser = LineParser()
        self.stats = LinkStats()
        #: the beat numbering (reader thread); its counters are ``stats.beats_rejected``
        self.sequence = BeatSequence()
        self.stats.beats_rejected = self.sequence.rejected
        #: offer the CRC16 line check to a device that announces it (False: stay on XOR8)
        self.use_crc = use_crc
        #: the check our lines carry: XOR8, or CRC16 once the device switched (``OK CRC16 ON``)
        self.check: Check = XOR8
        self.gaps: list[Gap] = []
        self.info: HelloInfo | None = None
        #: extensions the device announced (``CAPS``); empty for a plain protocol-v1 device
        self.capabilities: frozenset[str] = frozenset()
        #: the frame trigger while one runs (``set_frames``), on the unwrapped counter
        self.frame_train: FrameTrain | None = None
        self._fps = 0
        #: device time (unwrapped µs) of the last FRAMES reply: the anchor, or when it stopped
        self.frames_changed_us: int | None = None
        self.beats_dropped = 0
        self.last_sync: SyncSample | None = None
        self._unwrap = Unwrapper()
        self._unwrap_lock = threading.Lock()
        self._cmd_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._replies: queue.Queue[tuple[Message, int]] = queue.Queue()
        self._port: serial.SerialBase | None = None
        self._closing = threading.Event()
        self._handshake_due = threading.Event()
        self._threads: list[threading.Thread] = []
        self._tempo: int | None = None
        self._running = False
        self._index = 0
        self._late_reply_due = False
        self._rejected_in_row = 0
        self._empty_reads: list[int] = []

    # --- lifecycle -----------------------------------------------------------------------
    def _open_port(self) -> serial.SerialBase:
        try:
            return serial.serial_for_url(
                self.port_url, baudrate=self.baudrate, timeout=0.05, write_timeout=1.0
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(
                f"metronome: cannot open {self.port_url}: {exc}. Is it plugged in "
                "(see `rig devices`) and not held by another program?"
            ) from exc

    def open(self) -> HelloInfo:
        """Open the port, handshake and start the reader and sync threads."""
        self._closing.clear()
        self._port = self._open_port()
        self.transport = resolve_transport(
            self.transport_setting, self.port_url, self.baudrate, usb_ids=self.usb_ids
        )
        self._event("metronome-transport", self.transport.describe())
        reader = threading.Thread(target=self._read_loop, name="metronome-reader", daemon=True)
        reader.start()
        self._threads = [reader]
        try:
            self._handshake()
        except DeviceError:
            self.close()
            raise
        t = threading.Thread(target=self._sync_loop, name="metronome-sync", daemon=True)
        t.start()
        self._threads.append(t)
        return self.info

    def close(self) -> None:
        """Stop the metronome if it runs, stop the threads, close the port."""
        if self._running and self.connected:
            try:
                self.stop()
            except DeviceError:
                pass
        self._closing.set()
        for t in self._threads:
            t.join(timeout=2)
        self._threads = []
        port, self._port = self._port, None
        if port is not None:
            port.close()

    def __enter__(self) -> MetronomeLink:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._port is not None and not self._handshake_due.is_set()

    @property
    def synced(self) -> bool:
        """Connected with a clock fit and a TIME round trip in the last 2 s (beats get mapped;
        :attr:`locked` says whether the fit is also tight)."""
        s = self.last_sync
        return (
            self.connected
            and self.problem is None
            and self.clock.fit is not None
            and s is not None
            and time.monotonic_ns() - s.host_recv_ns < 2_000_000_000
        )

    @property
    def locked(self) -> bool:
        """Synced and the clock map's error bound within its lock threshold
        (:attr:`ClockMap.locked`)."""
        s = self.last_sync
        return (
            self.connected
            and self.problem is None
            and self.clock.locked
            and s is not None
            and time.monotonic_ns() - s.host_recv_ns < 2_000_000_000
        )

    # --- events --------------------------------------------------------------------------
    def _event(self, kind: str, message: str, host_ns: int | None = None) -> None:
        host_ns = time.monotonic_ns() if host_ns is None else host_ns
        log.info("event=%s port=%s %s", kind, self.port_url, message)
        if self.on_event:
            try:
                self.on_event(kind, host_ns, message)
            except Exception:  # a consumer's bug must not kill the link
                log.exception("on_event callback failed")

    def _lost(self, reason: str) -> None:
        with self._state_lock:
            port, self._port = self._port, None
        if port is None:
            return
        try:
            port.close()
        except Exception:
            pass
        now = time.monotonic_ns()
        self.gaps.append(Gap(now))
        self._handshake_due.set()
        self._event("metronome-unplugged", reason, now)

    # --- reader --------------------------------------------------------------------------
    def _read_loop(self) -> None:
        while not self._closing.is_set():
            port = self._port
            if port is None:
                if not self.reconnect:
                    return
                try:
                    self._port = self._open_port()
                except DeviceError:
                    self._closing.wait(0.1)
                continue
            try:
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if self._closing.is_set():
                    continue
                # "readiness to read but returned no data" once can be a scheduling hiccup on
                # a loaded host; an unplugged device repeats it (or raises EIO) at once
                if "returned no data" in str(exc):
                    self._empty_reads.append(time.monotonic_ns())
                    recent = [t for t in self._empty_reads if t > time.monotonic_ns() - 1e9]
                    self._empty_reads = recent
                    if len(recent) < 3:
                        self._closing.wait(0.01)
                        continue
                self._empty_reads = []
                self._lost(f"read failed: {exc}")
                continue
            if data:
                now = time.monotonic_ns()
                for msg in self.parser.feed(data):
                    self._dispatch(msg, now)

    def _unwrapped(self, raw: int) -> int:
        with self._unwrap_lock:
            return self._unwrap(raw)

    def _dispatch(self, msg: Message, now: int) -> None:
        if msg.word != "BEAT":
            self._observe_reply(msg)
            self._replies.put((msg, now))
            return
        n = parse_uint32(msg.args[0]) if len(msg.args) == 2 else None
        t = parse_uint32(msg.args[1]) if n is not None else None
        if t is None:
            self.stats.malformed += 1
            return
        with self._unwrap_lock:  # commit the reading only once the beat is accepted
            unwrapped = self._unwrap.peek(t)
            verdict = self.sequence.check(n, unwrapped)
            if not verdict.accepted:
                log.debug("beat n=%d t_us=%d rejected: %s", n, t, verdict.reason)
                return
            self._unwrap(t)
        self.stats.beats_missing = self.sequence.missing
        fit = self.clock.fit
        host = -1 if fit is None else fit.to_host_ns(unwrapped)
        bound = float("inf") if fit is None else fit.bound_ns(unwrapped)
        beat = Beat(
            n, t, unwrapped, host, self._index, now, bound, self.sequence.run, verdict.missing
        )
        self._index += 1
        self.stats.beats += 1
        if self.on_beat:
            try:
                self.on_beat(beat)
            except Exception:
                log.exception("on_beat callback failed")
        if self.beat_queue is not None:
            try:
                self.beat_queue.put_nowait(beat)
            except queue.Full:
                self.beats_dropped += 1

    def _observe_reply(self, msg: Message) -> None:
        """Follow the replies that change the beat numbering or the framing, in the order
        the lines came (the reader thread): a beat right after ``OK START`` is judged by it."""
        a = msg.args
        if msg.word != "OK" or not a:
            return
        if a[0] == "START" and len(a) == 2 and parse_uint32(a[1]) is not None:
            frame_us = 1e6 / self._fps if self._fps else 0.0
            self.sequence.started(self._unwrapped(int(a[1])), frame_us)
        elif a[0] == "STOP":
            self.sequence.stopped()
        elif a[0] == "TEMPO" and len(a) == 2 and parse_uint32(a[1]) is not None:
            if MIN_SPM <= int(a[1]) <= MAX_SPM:
                self.sequence.tempo(int(a[1]))
        elif a[:2] == ("CRC16", "ON"):
            # from this line on the device frames with CRC16 and accepts only that
            self.parser.accept = (CRC16,)
            self.check = CRC16

    # --- commands ------------------------------------------------------------------------
    def _command(
        self, body: str, expect: Callable[[Message], bool], timeout_s: float | None = None
    ) -> tuple[Message, int, int]:
        timeout_s = self.reply_timeout_s if timeout_s is None else timeout_s
        with self._cmd_lock:
            port = self._port
            if port is None:
                raise DeviceError(f"metronome on {self.port_url} is not connected")
            if self._late_reply_due:
                # the last command timed out: its reply may still come and would be taken for
                # this command's (a stale TIME reading looks like a fast round trip)
                try:
                    self._replies.get(timeout=self.reply_timeout_s)
                except queue.Empty:
                    pass
                self._late_reply_due = False
            while True:  # replies that arrived unasked are stale
                try:
                    self._replies.get_nowait()
                except queue.Empty:
                    break
            line = encode(body, CRC16 if body.startswith("CRC16") else self.check)
            send_ns = time.monotonic_ns()
            try:
                port.write(line)
            except serial.SerialTimeoutException as exc:  # stuck, not gone: no reconnect
                raise DeviceError(f"metronome on {self.port_url}: write timed out") from exc
            except (serial.SerialException, OSError) as exc:
                self._lost(f"write failed: {exc}")
                raise DeviceError(f"metronome on {self.port_url}: write failed: {exc}") from exc
            deadline = send_ns + int(timeout_s * 1e9)
            word = body.split()[0]
            while True:
                left = (deadline - time.monotonic_ns()) / 1e9
                if left <= 0:
                    self.stats.timeouts += 1
                    self._late_reply_due = True
                    raise ReplyTimeout(
                        f"metronome on {self.port_url}: no reply to {word} within {timeout_s:.2f} s"
                    )
                try:
                    msg, recv_ns = self._replies.get(timeout=left)
                except queue.Empty:
                    continue
                if (
                    msg.word == "ERR"
                    and len(msg.args) >= 2
                    and msg.args[1] in (word, body.split()[-1])
                ):
                    raise DeviceError(f"metronome rejected '{body}': {msg.body}")
                if expect(msg):
                    return msg, send_ns, recv_ns
                self.stats.malformed += msg.word not in ("HELLO", "OK", "TIME", "ERR", "CAPS")

    def hello(self, timeout_s: float | None = None) -> HelloInfo:
        """Send HELLO until the device answers (it ignores input while booting). HELLO goes
        out XOR8-framed and returns the device to XOR8 framing (``CRC16`` extension)."""
        self.parser.accept, self.check = ANY_CHECK, XOR8
        deadline = time.monotonic() + (self.hello_timeout_s if timeout_s is None else timeout_s)
        last: DeviceError | None = None
        while time.monotonic() < deadline:
            try:
                msg, _, _ = self._command(
                    "HELLO", lambda m: m.word == "HELLO", timeout_s=min(self.reply_timeout_s, 0.25)
                )
            except DeviceError as exc:
                last = exc
                if self._port is None and not self.reconnect:
                    break
                self._closing.wait(0.05)
                continue
            if len(msg.args) < 2 or msg.args[0] != "metronome":
                raise DeviceError(f"{self.port_url} is not a metronome: it answered '{msg.body}'")
            if msg.args[1] != str(PROTOCOL_VERSION):
                raise DeviceError(
                    f"metronome on {self.port_url} speaks protocol {msg.args[1]}, "
                    f"this rig speaks {PROTOCOL_VERSION}: update the firmware"
                )
            self.info = HelloInfo(PROTOCOL_VERSION, " ".join(msg.args[2:]))
            return self.info
        raise DeviceError(
            f"metronome on {self.port_url}: no HELLO within "
            f"{self.hello_timeout_s:.1f} s ({last}). Check the port and baud rate."
        )

    def query_capabilities(self) -> frozenset[str]:
        """Ask the device which protocol extensions it has (``CAPS``, after HELLO). A plain
        protocol-v1 device answers ``ERR UNKNOWN CAPS`` (or nothing): no extensions."""
        try:
            msg, _, _ = self._retried("CAPS", lambda m: m.word == "CAPS")
        except ReplyTimeout:
            caps: frozenset[str] = frozenset()
        except DeviceError:
            if self._port is None:
                raise
            caps = frozenset()
        else:
            caps = frozenset(msg.args)
        self.capabilities = caps
        return caps

    def switch_to_crc(self) -> bool:
        """Frame lines with CRC16 from now on, if the device announced ``CRC16`` (``CAPS``):
        ``CRC16 ON`` (itself CRC16-framed, which an XOR8 device of the extension accepts too,
        so a repeat after a lost reply is understood) answered by ``OK CRC16 ON``, the first
        CRC16-framed line. Returns whether the link now uses CRC16."""
        if not self.use_crc or "CRC16" not in self.capabilities:
            return False
        try:
            self._retried("CRC16 ON", lambda m: m.word == "OK" and m.args[:2] == ("CRC16", "ON"))
        except DeviceError as exc:
            if self._port is None:
                raise
            # the device may have switched with both replies lost: HELLO returns it to XOR8
            self.hello()
            self._event("metronome-check", f"XOR8 line check: CRC16 ON failed ({exc})")
            return False
        return self.check is CRC16

    def set_frames(self, fps: int) -> FrameTrain | None:
        """Drive the frame trigger at ``fps`` pulses per second (1-1000), or stop it (0).

        Returns the train (pulse 0's time on the unwrapped device counter), None when stopped.
        While beats run the device anchors the train on the next beat, else ~50 ms ahead;
        ``start`` then puts beat 0 on a pulse. A reconnect sets the rate again (a new anchor:
        event ``frame-trigger``).

        Raises
        ------
        DeviceError
            The device did not announce ``FRAMES`` (firmware without a frame trigger), the
            rate is out of range, or the device refused it.
        """
        fps = int(fps)
        if not 0 <= fps <= MAX_FPS:
            raise DeviceError(f"frame trigger rate {fps} Hz is outside 0-{MAX_FPS}")
        if "FRAMES" not in self.capabilities:
            firmware = self.info.firmware if self.info else "?"
            raise DeviceError(
                f"metronome on {self.port_url} (firmware {firmware}) has no frame trigger: it "
                "does not announce FRAMES after HELLO. Flash the project's firmware "
                '(docs/firmware.md) or set the cameras\' trigger = "free"'
            )
        msg, _, _ = self._retried(
            f"FRAMES {fps}",
            lambda m: (
                m.word == "OK"
                and m.args[:1] == ("FRAMES",)
                and len(m.args) == 3
                and parse_uint32(m.args[1]) is not None
                and parse_uint32(m.args[2]) is not None
            ),
        )
        got = int(msg.args[1])
        if got != fps:
            raise DeviceError(f"metronome answered FRAMES {fps} with '{msg.body}'")
        self._fps = fps
        self.frames_changed_us = self._unwrapped(int(msg.args[2]))
        self.frame_train = FrameTrain(fps, self.frames_changed_us) if fps else None
        return self.frame_train

    def set_tempo(self, spm: int) -> int:
        """Set the tempo in strokes (beats) per minute, 30-600."""
        spm = int(spm)
        if not MIN_SPM <= spm <= MAX_SPM:
            raise DeviceError(f"tempo {spm} spm is outside {MIN_SPM}-{MAX_SPM}")
        self._retried(f"TEMPO {spm}", lambda m: m.word == "OK" and m.args[:1] == ("TEMPO",))
        self._tempo = spm
        return spm

    def _retried(self, body: str, expect, attempts: int = 3) -> tuple[Message, int, int]:
        """A schedule command, sent again (up to ``attempts`` in all) while its reply is lost
        (a corrupted line is dropped by the parser): TEMPO, STOP, FRAMES and CRC16 ON are
        idempotent, a repeated START restarts the beats from 0, which the device does for any
        START (and the beat numbering follows the last ``OK START`` seen)."""
        for _ in range(attempts - 1):
            weak = self.parser.stats.weak_checksum
            try:
                return self._command(body, expect)
            except ReplyTimeout:
                if self._port is None:
                    raise
                log.info("event=command-retry port=%s command=%s", self.port_url, body)
                if self.check is CRC16 and self.parser.stats.weak_checksum > weak:
                    self._reframe()
        return self._command(body, expect)

    def _reframe(self) -> None:
        """XOR8 lines came while CRC16 is on: the device is back on XOR8 (a HELLO it took
        for another host's, a reset the port did not show). HELLO puts both sides on XOR8,
        then CRC16 is switched on again."""
        self._event("metronome-check", "XOR8 lines while CRC16 is on: negotiating again")
        self.hello()
        self.switch_to_crc()

    def _ok_time(self, word: str) -> int:
        msg, _, _ = self._retried(
            word,
            lambda m: (
                m.word == "OK"
                and m.args[:1] == (word,)
                and len(m.args) == 2
                and parse_uint32(m.args[1]) is not None
            ),
        )
        return int(msg.args[1])

    def start(self) -> int:
        """Start beating (beat 0 at the returned device µs)."""
        t = self._ok_time("START")
        self._running = True
        return t

    def stop(self) -> int:
        """Stop beating; returns the device µs of the stop."""
        self._running = False
        return self._ok_time("STOP")

    def time_roundtrip(self) -> SyncSample:
        """One TIME round trip; the sample is added to :attr:`clock` and sent to ``on_sync``."""
        msg, send_ns, recv_ns = self._command(
            "TIME",
            lambda m: m.word == "TIME" and len(m.args) == 1 and parse_uint32(m.args[0]) is not None,
        )
        raw = int(msg.args[0])
        n_out, n_in = len(encode("TIME", self.check)), len(encode(msg.body, self.check))
        w_out, w_in = self.transport.wire_ns(n_out), self.transport.wire_ns(n_in)
        if w_out + w_in and recv_ns - send_ns < 0.95 * (w_out + w_in):
            self._no_wire(recv_ns - send_ns, w_out + w_in, n_out + n_in)
            w_out = w_in = 0
        sample = SyncSample(send_ns, recv_ns, raw, self._unwrapped(raw), w_out, w_in)
        if self._plausible(sample):
            self.clock.add(sample)
            self.last_sync = sample
        if self.on_sync:
            try:
                self.on_sync(sample)
            except Exception:
                log.exception("on_sync callback failed")
        return sample

    def _no_wire(self, rtt_ns: int, wire_ns: int, n_bytes: int) -> None:
        """A round trip faster than the wire it assumes: there is no such wire."""
        t = self.transport
        what = (
            f"TIME round trip of {rtt_ns / 1e6:.3f} ms is shorter than the {wire_ns / 1e6:.3f} ms "
            f"its {n_bytes} bytes take on a UART at {t.baud:.0f} baud"
        )
        if t.setting == "uart":
            self.problem = (
                f"metronome on {self.port_url}: {what}, so it is not behind such a UART. Set "
                "metronome.transport = \"usb\" (native USB) or \"auto\", or the UART's real "
                "metronome.baudrate"
            )
            self._event("metronome-transport-mismatch", self.problem)
            raise TransportMismatch(self.problem)
        self.transport = LinkTransport("usb", None, t.setting, f"{what} ({t.reason})")
        self.clock.reset()
        self._event(
            "metronome-transport",
            f"{what}: no wire time from now on, clock map refitted. Set metronome.transport = "
            "\"usb\" to skip this guess",
        )

    def _plausible(self, sample: SyncSample) -> bool:
        """A locked map rejects a reading that can not lie between its send and receive
        (a reply to an earlier request); many in a row mean the device clock jumped."""
        fit = self.clock.fit
        if fit is None or not self.clock.locked:
            return True
        at = fit.to_host_ns(sample.device_us_unwrapped)
        tol = 5_000_000 + 4 * fit.spread_ns
        if sample.lo_ns - tol <= at <= sample.hi_ns + tol:
            self._rejected_in_row = 0
            return True
        self.stats.rejected_samples += 1
        self._rejected_in_row += 1
        if self._rejected_in_row >= 5:
            self._rejected_in_row = 0
            self.clock.reset()
            self._event("clock-reset", "5 TIME readings in a row off the clock map: refitting")
            return True
        return False

    # --- handshake and sync --------------------------------------------------------------
    def _handshake(self) -> None:
        reconnecting = bool(self.gaps) and self.gaps[-1].end_ns is None
        self.hello()
        self.query_capabilities()
        self.switch_to_crc()
        if reconnecting and not self._same_counter():
            # The board rebooted with the port (DTR reset): new counter epoch, new clock map.
            with self._unwrap_lock:
                self._unwrap.restart()
            self.clock.reset()
            self._event("metronome-reset", "the device counter restarted: new clock map")
        for _ in range(self.burst):
            try:
                self.time_roundtrip()
            except TransportMismatch:
                raise
            except DeviceError:
                if self._port is None:
                    raise
        self._handshake_due.clear()
        if reconnecting:
            gap = self.gaps[-1]
            gap.end_ns = time.monotonic_ns()
            self.stats.reconnects += 1
            if self._fps:  # before START, so beat 0 is on a pulse again
                train = self.set_frames(self._fps)
                self._event(
                    "frame-trigger",
                    f"fps={train.fps} anchor_us={train.anchor_us} (set again after the reconnect)",
                )
            if self._running:
                if self._tempo is not None:
                    self.set_tempo(self._tempo)
                self.start()
            self._event(
                "metronome-reconnected",
                f"gap {(gap.end_ns - gap.start_ns) / 1e9:.3f} s",
                gap.end_ns,
            )

    def _same_counter(self) -> bool:
        """After a reconnect: does the device counter still follow the old clock map (within
        50 ms)? Then the board did not reset and the map and the unwrapping carry on."""
        fit = self.clock.fit
        if fit is None:
            return False
        try:
            msg, send_ns, recv_ns = self._command(
                "TIME",
                lambda m: (
                    m.word == "TIME" and len(m.args) == 1 and parse_uint32(m.args[0]) is not None
                ),
            )
        except DeviceError:
            return False
        mid = send_ns // 2 + recv_ns // 2
        predicted_us = fit.ref_us + (mid - fit.offset_ns) / (fit.slope * 1000.0)
        diff = (int(msg.args[0]) - int(round(predicted_us))) % COUNTER_MOD
        diff = diff - COUNTER_MOD if diff >= COUNTER_MOD // 2 else diff
        return abs(diff) < 50_000

    def _sync_loop(self) -> None:
        def interval() -> float:
            if self.sync_interval_s <= 0:
                return 0.1
            if self.clock.locked:
                return self.sync_interval_s
            return min(self.sync_interval_s, self.acquire_interval_s)

        while not self._closing.wait(interval()):
            if self._port is None or self.problem is not None:
                continue
            weak = self.parser.stats.weak_checksum
            try:
                if self._handshake_due.is_set():
                    self._handshake()
                elif self.sync_interval_s > 0:
                    self.time_roundtrip()
            except DeviceError as exc:
                log.debug("sync: %s", exc)
                if (
                    isinstance(exc, ReplyTimeout)
                    and self.check is CRC16
                    and self.parser.stats.weak_checksum > weak
                ):
                    try:
                        self._reframe()
                    except DeviceError as again:
                        log.debug("sync: %s", again)

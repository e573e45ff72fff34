"""Which transport a metronome sits behind, and so how long its bytes spend on a wire.

A ``TIME`` reading is stamped when the request's last byte reached the device; its reply's
last byte reaches the host some time later. Behind a UART (a USB-serial bridge: an Uno's
16U2, FTDI, CH340, CP210x) each byte takes 10 bits at the UART's real rate, and the clock map
must narrow each round trip by that time. A board with native USB (Leonardo, Micro, Teensy,
RP2040, STM32) has no such wire: narrowing its round trips would bias the map by ~0.5 ms.

:func:`resolve_transport` turns the rig setting (``metronome.transport`` = ``"auto"``,
``"uart"`` or ``"usb"``, and ``metronome.baudrate``) into a :class:`LinkTransport`. ``auto``
looks up the port's USB vendor:product ids (pyserial's ``list_ports``) in :data:`BOARDS`;
a pseudo-terminal or a pyserial URL has no wire; an unknown USB device is taken for a bridge.

USB ids of simulated devices. A pty has no USB ids, so device models announce theirs
through :func:`register_usb_ids` (same process) or the environment variable
``VISEMECAP_METRONOME_USB_IDS="/dev/pts/7=2341:8036,/tmp/metro=2341:8036"`` (a rig in
another process); both are looked up before ``list_ports``.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass

USB_IDS_ENV = "VISEMECAP_METRONOME_USB_IDS"
TRANSPORTS = ("auto", "uart", "usb")


def avr_u2x_baud(nominal: float, f_cpu: float = 16e6) -> float:
    """The rate an AVR UART at double speed (U2X) really runs at for a nominal one: the
    divisor is rounded to an integer (16 MHz, 115200 -> 117647, +2.1 %)."""
    divisor = int((f_cpu / 8 + nominal / 2) // nominal)
    return f_cpu / 8 / divisor


@dataclass(frozen=True)
class Board:
    """A USB device a metronome is commonly built on. ``transport`` is ``"uart"`` (a bridge
    in front of the microcontroller's UART) or ``"usb"`` (native USB, no wire);
    ``avr_16mhz``: the UART is an AVR's at 16 MHz with U2X, whose real rate differs from the
    nominal one (the bridge of an Uno is itself such an AVR)."""

    name: str
    transport: str
    avr_16mhz: bool = False


#: USB vendor:product ids of common metronome boards (docs/metronome.md has the same table).
BOARDS: dict[tuple[int, int], Board] = {
    (0x2341, 0x0043): Board("Arduino Uno R3 (ATmega16U2 bridge)", "uart", avr_16mhz=True),
    (0x2341, 0x0001): Board("Arduino Uno (ATmega8U2 bridge)", "uart", avr_16mhz=True),
    (0x2A03, 0x0043): Board("Arduino Uno (arduino.org, 16U2 bridge)", "uart", avr_16mhz=True),
    (0x2341, 0x0042): Board("Arduino Mega 2560 R3 (16U2 bridge)", "uart", avr_16mhz=True),
    (0x2341, 0x8036): Board("Arduino Leonardo (native USB)", "usb"),
    (0x2341, 0x8037): Board("Arduino Micro (native USB)", "usb"),
    (0x16C0, 0x0483): Board("Teensy USB serial (native USB)", "usb"),
    (0x2E8A, 0x000A): Board("Raspberry Pi RP2040, Pico SDK (native USB)", "usb"),
    (0x2E8A, 0x0005): Board("Raspberry Pi RP2040, MicroPython (native USB)", "usb"),
    (0x0483, 0x5740): Board("STM32 virtual COM port (native USB)", "usb"),
    (0x239A, 0x800B): Board("Adafruit Feather 32u4 (native USB)", "usb"),
    (0x0403, 0x6001): Board("FTDI FT232R bridge", "uart"),
    (0x0403, 0x6015): Board("FTDI FT231X bridge", "uart"),
    (0x1A86, 0x7523): Board("CH340 bridge (Nano clones)", "uart"),
    (0x10C4, 0xEA60): Board("Silicon Labs CP210x bridge", "uart"),
}

_registered: dict[str, tuple[int, int]] = {}
_registered_lock = threading.Lock()


def register_usb_ids(path: str, ids: tuple[int, int] | None) -> None:
    """Announce the USB ids of a simulated device at ``path`` (None forgets it)."""
    with _registered_lock:
        key = os.path.realpath(path)
        if ids is None:
            _registered.pop(key, None)
        else:
            _registered[key] = (int(ids[0]), int(ids[1]))


def _env_ids() -> dict[str, tuple[int, int]]:
    out = {}
    for item in filter(None, os.environ.get(USB_IDS_ENV, "").split(",")):
        path, _, ids = item.rpartition("=")
        vid, _, pid = ids.partition(":")
        try:
            out[os.path.realpath(path)] = (int(vid, 16), int(pid, 16))
        except ValueError:
            continue  # a malformed entry names no device
    return out


def usb_ids_of(port: str) -> tuple[int, int] | None:
    """USB (vendor, product) of a serial port: announced simulated ids first, then pyserial's
    ``list_ports``; None for a port that is not a USB device (or not found)."""
    key = os.path.realpath(port)
    with _registered_lock:
        if key in _registered:
            return _registered[key]
    env = _env_ids()
    if key in env:
        return env[key]
    try:
        from serial.tools import list_ports

        for info in list_ports.comports():
            if info.vid is not None and os.path.realpath(info.device) == key:
                return (info.vid, info.pid)
    except Exception:  # no sysfs, no permission: the port just has no known ids
        return None
    return None


def is_pty(port: str) -> bool:
    """A Unix98 pseudo-terminal (``/dev/pts/N``, or a link to one)."""
    return os.path.realpath(port).startswith("/dev/pts/")


@dataclass(frozen=True)
class LinkTransport:
    """The resolved transport: ``kind`` ``"uart"`` (``baud`` = the UART's real rate, used
    for wire times), ``"usb"`` or ``"pty"`` (no wire); ``setting`` what the config asked;
    ``reason`` how it was decided (for the log and the messages)."""

    kind: str
    baud: float | None
    setting: str
    reason: str

    @property
    def has_wire(self) -> bool:
        return self.kind == "uart"

    def wire_ns(self, n_bytes: int) -> int:
        """Time ``n_bytes`` spend on the wire (10 bits each, 8N1); 0 without a wire."""
        return int(n_bytes * 10 * 1e9 / self.baud) if self.has_wire else 0

    def describe(self) -> str:
        if self.has_wire:
            return f"UART at {self.baud:.0f} baud ({self.reason})"
        return f"{'native USB' if self.kind == 'usb' else 'no'} wire ({self.reason})"


def resolve_transport(
    setting: str, port: str, baudrate: float, usb_ids: tuple[int, int] | None = None
) -> LinkTransport:
    """What ``metronome.transport`` means for this port.

    Parameters
    ----------
    setting : "auto", "uart" or "usb"
    port : str
        The serial port or pyserial URL.
    baudrate : float
        ``metronome.baudrate``: the nominal rate (for ``"uart"``, the real rate of its UART).
    usb_ids : (int, int), optional
        Already known ids (else :func:`usb_ids_of` looks them up, for ``auto``).
    """
    if setting not in TRANSPORTS:
        raise ValueError(f"metronome.transport must be one of {TRANSPORTS}, got {setting!r}")
    if setting == "uart":
        return LinkTransport("uart", float(baudrate), setting, "metronome.transport = 'uart'")
    if setting == "usb":
        return LinkTransport("usb", None, setting, "metronome.transport = 'usb'")
    ids = usb_ids if usb_ids is not None else usb_ids_of(port)
    if ids is not None:
        tag = f"USB {ids[0]:04x}:{ids[1]:04x}"
        board = BOARDS.get(ids)
        if board is None:
            return LinkTransport(
                "uart", float(baudrate), setting, f"{tag}, unknown board: taken for a bridge"
            )
        if board.transport == "usb":
            return LinkTransport("usb", None, setting, f"{tag} {board.name}")
        baud = avr_u2x_baud(baudrate) if board.avr_16mhz else float(baudrate)
        return LinkTransport("uart", baud, setting, f"{tag} {board.name}")
    if "://" in port:
        return LinkTransport("pty", None, setting, "a pyserial URL")
    if is_pty(port):
        return LinkTransport("pty", None, setting, "a pseudo-terminal without USB ids")
    return LinkTransport("uart", float(baudrate), setting, "a serial port without USB ids")

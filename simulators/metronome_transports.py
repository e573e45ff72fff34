"""How a metronome's bytes travel between the host and the device, in host time.

A transport answers two questions for a device model, both in host ``CLOCK_MONOTONIC`` ns:

- :meth:`Transport.to_device`: the host finished writing an ``nbytes`` line at ``t_ns``;
  when has the device received its last byte (the instant a ``TIME`` request is stamped)?
- :meth:`Transport.to_host`: the device has an ``nbytes`` line ready at ``t_ns``; when can the
  host read its last byte?

Every transport keeps lines first in, first out in each direction: a line never overtakes the
one before it, whatever latency it draws. Three kinds of device, as labs wire them:

:class:`PtyTransport`
    A bare pseudo-terminal: only the host stack's latency, no wire.
:class:`UartTransport`
    A microcontroller's UART behind a USB-serial bridge (an Uno's 16U2, FTDI, CH340): the
    bridge's USB latency, then every byte takes 10 bits (8N1) at the UART's real rate, one
    after the other on the wire.
:class:`UsbTransport`
    A microcontroller with native USB (Leonardo, Teensy, RP2040): no wire, but data moves only
    in the host controller's 1 ms full-speed frames, on a frame grid of its own phase.

``usb_ids`` is the ``(vendor, product)`` pair pyserial's ``list_ports`` reports for such a
device (None for a bare pty); the device models publish it so a rig's ``transport = "auto"``
can be exercised although a pty has no USB ids.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

#: USB ids the models report by default (the boards of the table in docs/metronome.md).
FTDI_FT232R = (0x0403, 0x6001)
ARDUINO_UNO_16U2 = (0x2341, 0x0043)
ARDUINO_LEONARDO = (0x2341, 0x8036)


@dataclass
class FifoLatency:
    """Uniform per-line latency in ``[lo_ms, hi_ms]``, first in first out.

    ``delay(t_ns)`` is ``max(t_ns + U(lo, hi), previous result)``: a line that drew a short
    latency waits behind the one before it.
    """

    lo_ms: float = 0.1
    hi_ms: float = 5.0
    rng: random.Random = field(default_factory=random.Random)
    _last_ns: int = -(2**62)

    def delay(self, t_ns: int) -> int:
        d = t_ns + int(self.rng.uniform(self.lo_ms, self.hi_ms) * 1e6)
        self._last_ns = max(d, self._last_ns)
        return self._last_ns


class Transport:
    """Base: no latency at all (see the module docstring)."""

    name = "ideal"
    usb_ids: tuple[int, int] | None = None

    def to_device(self, t_ns: int, nbytes: int) -> int:
        return t_ns

    def to_host(self, t_ns: int, nbytes: int) -> int:
        return t_ns


class PtyTransport(Transport):
    """A bare pseudo-terminal: FIFO latency each way, no wire, no USB ids."""

    name = "pty"

    def __init__(self, latency_ms=(0.1, 5.0), seed: int = 0):
        rng = random.Random(seed)
        self.out = FifoLatency(*latency_ms, rng=random.Random(rng.random()))
        self.back = FifoLatency(*latency_ms, rng=random.Random(rng.random()))

    def to_device(self, t_ns: int, nbytes: int) -> int:
        return self.out.delay(t_ns)

    def to_host(self, t_ns: int, nbytes: int) -> int:
        return self.back.delay(t_ns)


class UartTransport(PtyTransport):
    """A UART at ``baud`` bits/s behind a USB bridge: the bridge's FIFO latency, then 10 bits
    per byte on a wire that carries one byte at a time in each direction.

    Host to device: the line reaches the bridge after the latency, then its bytes cross the
    wire (after any bytes still on it). Device to host: the bytes cross the wire first, then
    the bridge's latency.
    """

    name = "uart"

    def __init__(
        self,
        baud: float = 115200,
        latency_ms=(0.1, 5.0),
        seed: int = 0,
        usb_ids: tuple[int, int] | None = FTDI_FT232R,
    ):
        super().__init__(latency_ms, seed)
        self.baud = float(baud)
        self.usb_ids = usb_ids
        self._out_free_ns = -(2**62)
        self._back_free_ns = -(2**62)

    def wire_ns(self, nbytes: int) -> int:
        return int(math.ceil(nbytes * 10 * 1e9 / self.baud))

    def to_device(self, t_ns: int, nbytes: int) -> int:
        at_bridge = self.out.delay(t_ns)
        self._out_free_ns = max(at_bridge, self._out_free_ns) + self.wire_ns(nbytes)
        return self._out_free_ns

    def to_host(self, t_ns: int, nbytes: int) -> int:
        self._back_free_ns = max(t_ns, self._back_free_ns) + self.wire_ns(nbytes)
        return self.back.delay(self._back_free_ns)


class UsbTransport(PtyTransport):
    """Native USB full speed: FIFO host-stack latency, data moving only at the host
    controller's frame starts (every ``frame_ms``, grid phase ``phase_ns``); no wire time.

    Host to device: the stack's latency, then the next frame start carries the OUT data.
    Device to host: the data waits in the IN endpoint for the next frame's poll, then the
    stack's latency.
    """

    name = "usb"

    def __init__(
        self,
        latency_ms=(0.1, 5.0),
        seed: int = 0,
        frame_ms: float = 1.0,
        usb_ids: tuple[int, int] | None = ARDUINO_LEONARDO,
    ):
        super().__init__(latency_ms, seed)
        self.frame_ns = int(frame_ms * 1e6)
        self.phase_ns = random.Random(seed + 1).randrange(self.frame_ns)
        self.usb_ids = usb_ids

    def next_frame_ns(self, t_ns: int) -> int:
        """The first frame start at or after ``t_ns``."""
        k = -((self.phase_ns - t_ns) // self.frame_ns)  # ceil((t - phase) / frame)
        return self.phase_ns + k * self.frame_ns

    def to_device(self, t_ns: int, nbytes: int) -> int:
        return self.next_frame_ns(self.out.delay(t_ns))

    def to_host(self, t_ns: int, nbytes: int) -> int:
        return self.back.delay(self.next_frame_ns(t_ns))


def make_transport(
    kind: str,
    *,
    baud: float = 115200,
    latency_ms=(0.1, 5.0),
    seed: int = 0,
    usb_ids: tuple[int, int] | None | str = "default",
) -> Transport:
    """A transport by name: ``"pty"``, ``"uart"`` (at ``baud``) or ``"usb"``.

    ``usb_ids="default"`` keeps the kind's own ids (FTDI for a UART, a Leonardo for USB).
    """
    if kind == "pty":
        return PtyTransport(latency_ms, seed)
    extra = {} if usb_ids == "default" else {"usb_ids": usb_ids}
    if kind == "uart":
        return UartTransport(baud, latency_ms, seed, **extra)
    if kind == "usb":
        return UsbTransport(latency_ms, seed, **extra)
    raise ValueError(f"transport must be 'pty', 'uart' or 'usb', got {kind!r}")

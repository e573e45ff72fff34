"""Metronome wire protocol v1: line framing, checksums and a parser that never crashes.

Every line is ``BODY*HH\\n`` (``\\r\\n`` accepted), ASCII, where ``HH`` is the XOR of the
bytes of ``BODY`` as two upper-case hex digits (:data:`XOR8`). The ``CRC16`` extension
(negotiated after HELLO, docs/metronome.md) frames lines as ``BODY*HHHH\\n`` instead, ``HHHH``
the CRC-16/CCITT-FALSE of ``BODY`` (:data:`CRC16`). Both directions use the same framing, so
the same :class:`LineParser` serves the rig (device -> host) and the virtual metronome
(host -> device); which checks it accepts is a parameter (``accept``).

Limits: we *send* at most ``MAX_LINE`` (64) bytes including the ``\\n``; we *accept* up to
64 bytes before the terminator (be strict in what you send, lenient in what you accept).
Anything longer is discarded up to the next ``\\n`` and counted as ``too_long``.
"""

from __future__ import annotations

import binascii
from collections.abc import Callable
from dataclasses import dataclass, field

MAX_LINE = 64
PROTOCOL_VERSION = 1
MIN_SPM, MAX_SPM = 30, 600
COUNTER_BITS = 32
COUNTER_MOD = 1 << COUNTER_BITS


def wire_ns(n_bytes: int, baud: int) -> int:
    """Time ``n_bytes`` take on an 8N1 serial line (10 bits each), ns."""
    return int(n_bytes * 10 * 1_000_000_000 // baud)


def checksum(body: bytes) -> int:
    """XOR of the bytes of ``body`` (0-255)."""
    value = 0
    for b in body:
        value ^= b
    return value


def crc16(body: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``body`` (0-65535): polynomial 0x1021, initial value 0xFFFF, no
    reflection, no final XOR; ``crc16(b"123456789") == 0x29B1``.

    The standard library's ``binascii.crc_hqx`` is this CRC with the initial value given
    (``crc_hqx(data, 0)`` is the XMODEM variant, 0x31C3 for the same check string).
    """
    return binascii.crc_hqx(body, 0xFFFF)


@dataclass(frozen=True)
class Check:
    """A line check: its name on the wire (``CAPS``), its number of hex digits after ``*``
    and the function of the body it is."""

    name: str
    digits: int
    of: Callable[[bytes], int]

    def frame(self, body: bytes) -> bytes:
        """``BODY*<digits hex>\\n``."""
        return body + b"*%0*X\n" % (self.digits, self.of(body))


#: protocol v1's 8-bit XOR: any change of an even number of bits in one bit column passes it
XOR8 = Check("XOR8", 2, checksum)
#: the CRC16 extension: every error of up to 3 bits and every burst up to 16 bits is caught
CRC16 = Check("CRC16", 4, crc16)
#: what a parser accepts before the CRC16 extension is switched on (a CRC line is stronger)
ANY_CHECK = (XOR8, CRC16)


def encode(body: str, check: Check = XOR8) -> bytes:
    """Frame ``body`` as ``BODY*HH\\n`` (or ``BODY*HHHH\\n`` with ``check=CRC16``).

    Raises
    ------
    ValueError
        If the body is not printable ASCII, contains ``*`` or the framed line would exceed
        ``MAX_LINE`` bytes.
    """
    raw = body.encode("ascii")
    if any(b < 0x20 or b > 0x7E for b in raw) or b"*" in raw:
        raise ValueError(f"line body must be printable ASCII without '*': {body!r}")
    line = check.frame(raw)
    if len(line) > MAX_LINE:
        raise ValueError(f"line of {len(line)} bytes exceeds {MAX_LINE}: {body!r}")
    return line


@dataclass(frozen=True)
class Message:
    """One checked line: its first word, the remaining words and the check it carried."""

    word: str
    args: tuple[str, ...]
    check: Check | None = field(default=None, compare=False)

    @property
    def body(self) -> str:
        return " ".join((self.word,) + self.args)


@dataclass
class ParserStats:
    """Counts of what the parser saw; every discarded line lands in exactly one counter."""

    good: int = 0
    bad_checksum: int = 0
    missing_checksum: int = 0
    weak_checksum: int = 0  # a well-formed XOR8 line once only CRC16 lines are accepted
    too_long: int = 0
    not_ascii: int = 0
    empty: int = 0

    @property
    def bad(self) -> int:
        return (
            self.bad_checksum
            + self.missing_checksum
            + self.weak_checksum
            + self.too_long
            + self.not_ascii
        )

    def as_dict(self) -> dict[str, int]:
        return {
            k: getattr(self, k)
            for k in (
                "good",
                "bad_checksum",
                "missing_checksum",
                "weak_checksum",
                "too_long",
                "not_ascii",
                "empty",
            )
        }


def decode_line(line: bytes, accept: tuple[Check, ...] = ANY_CHECK) -> Message | str:
    """Check one line (terminator already removed).

    ``accept``: the checks a line may carry (told apart by their number of hex digits). A
    line framed with a known check that is not accepted is ``weak_checksum``.

    Returns
    -------
    Message or str
        The message, or the name of the :class:`ParserStats` counter that rejects it.
    """
    if line.endswith(b"\r"):
        line = line[:-1]
    if not line.strip():
        return "empty"
    if any(b < 0x20 or b > 0x7E for b in line):
        return "not_ascii"
    star = line.rfind(b"*")
    digits = len(line) - star - 1
    kind = next((c for c in ANY_CHECK if c.digits == digits), None)
    if star < 0 or kind is None:
        return "missing_checksum"
    if kind not in accept:
        return "weak_checksum"
    body, hh = line[:star], line[star + 1 :]
    if not all(c in b"0123456789ABCDEF" for c in hh) or int(hh, 16) != kind.of(body):
        return "bad_checksum"
    words = body.decode("ascii").split()
    if not words:
        return "empty"
    return Message(words[0], tuple(words[1:]), kind)


@dataclass
class LineParser:
    """Incremental parser: feed it any bytes, get the good messages back.

    Partial lines are kept until their terminator arrives; lines over ``MAX_LINE`` bytes are
    discarded through the next ``\\n``. It never raises on input. ``accept`` (the checks a
    line may carry) may be changed between two :meth:`feed` calls.
    """

    stats: ParserStats = field(default_factory=ParserStats)
    accept: tuple[Check, ...] = ANY_CHECK
    _buf: bytearray = field(default_factory=bytearray)
    _discarding: bool = False

    def feed(self, data: bytes) -> list[Message]:
        out: list[Message] = []
        start = 0
        while True:
            nl = data.find(b"\n", start)
            chunk = data[start:] if nl < 0 else data[start:nl]
            if not self._discarding:
                self._buf += chunk
                if len(self._buf) > MAX_LINE:
                    self._discarding = True
                    self._buf.clear()
            if nl < 0:
                return out
            if self._discarding:
                self.stats.too_long += 1
                self._discarding = False
            else:
                result = decode_line(bytes(self._buf), self.accept)
                self._buf.clear()
                if isinstance(result, Message):
                    self.stats.good += 1
                    out.append(result)
                else:
                    setattr(self.stats, result, getattr(self.stats, result) + 1)
            start = nl + 1


def parse_uint32(word: str) -> int | None:
    """A decimal unsigned 32-bit integer, or None when the word is not one."""
    if not word.isdigit() or len(word) > 10:
        return None
    value = int(word)
    return value if value < COUNTER_MOD else None


def unwrap_step(last_raw: int, last_unwrapped: int, raw: int) -> int:
    """Unwrap a 32-bit counter reading next to a known one.

    The signed difference modulo 2**32 is taken, so readings slightly *earlier* than the
    last one (a beat stamped before a TIME reply that was sent first) unwrap correctly too.
    """
    delta = (raw - last_raw) % COUNTER_MOD
    if delta >= COUNTER_MOD // 2:
        delta -= COUNTER_MOD
    return last_unwrapped + delta


@dataclass
class Unwrapper:
    """Stateful 32-bit counter unwrapper (readings must be within ±35 min of each other)."""

    base: int = 0
    _last_raw: int | None = None
    _last: int = 0

    def peek(self, raw: int) -> int:
        """The value :meth:`__call__` would return, without taking the reading in (a reading
        not yet known to be good must not move the unwrapping)."""
        if self._last_raw is None:
            return self.base + raw
        return unwrap_step(self._last_raw, self._last, raw)

    def __call__(self, raw: int) -> int:
        if self._last_raw is None:
            value = self.base + raw
        else:
            value = unwrap_step(self._last_raw, self._last, raw)
        if self._last_raw is None or value > self._last:
            self._last_raw, self._last = raw, value
        return value

    @property
    def last(self) -> int | None:
        return None if self._last_raw is None else self._last

    def restart(self) -> None:
        """New device epoch (the board reset): continue above the last value, keeping
        ``unwrapped % 2**32 == raw``."""
        if self._last_raw is not None:
            self.base = (self._last // COUNTER_MOD + 1) * COUNTER_MOD
        self._last_raw = None

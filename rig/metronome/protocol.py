"""Metronome wire protocol v1: line framing, checksums and a parser that never crashes.

Every line is ``BODY*HH\\n`` (``\\r\\n`` accepted), ASCII, where ``HH`` is the XOR of the
bytes of ``BODY`` as two upper-case hex digits. Both directions use the same framing, so
the same :class:`LineParser` serves the rig (device -> host) and the virtual metronome
(host -> device).

Limits: we *send* at most ``MAX_LINE`` (64) bytes including the ``\\n``; we *accept* up to
64 bytes before the terminator (be strict in what you send, lenient in what you accept).
Anything longer is discarded up to the next ``\\n`` and counted as ``too_long``.
"""

from __future__ import annotations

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


def encode(body: str) -> bytes:
    """Frame ``body`` as ``BODY*HH\\n``.

    Raises
    ------
    ValueError
        If the body is not printable ASCII, contains ``*`` or the framed line would exceed
        ``MAX_LINE`` bytes.
    """
    raw = body.encode("ascii")
    if any(b < 0x20 or b > 0x7E for b in raw) or b"*" in raw:
        raise ValueError(f"line body must be printable ASCII without '*': {body!r}")
    line = raw + b"*%02X\n" % checksum(raw)
    if len(line) > MAX_LINE:
        raise ValueError(f"line of {len(line)} bytes exceeds {MAX_LINE}: {body!r}")
    return line


@dataclass(frozen=True)
class Message:
    """One checked line: its first word and the remaining words."""

    word: str
    args: tuple[str, ...]

    @property
    def body(self) -> str:
        return " ".join((self.word,) + self.args)


@dataclass
class ParserStats:
    """Counts of what the parser saw; every discarded line lands in exactly one counter."""

    good: int = 0
    bad_checksum: int = 0
    missing_checksum: int = 0
    too_long: int = 0
    not_ascii: int = 0
    empty: int = 0

    @property
    def bad(self) -> int:
        return self.bad_checksum + self.missing_checksum + self.too_long + self.not_ascii

    def as_dict(self) -> dict[str, int]:
        return {
            k: getattr(self, k)
            for k in ("good", "bad_checksum", "missing_checksum", "too_long", "not_ascii", "empty")
        }


def decode_line(line: bytes) -> Message | str:
    """Check one line (terminator already removed).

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
    if star < 0 or len(line) - star != 3:
        return "missing_checksum"
    body, hh = line[:star], line[star + 1 :]
    if not all(c in b"0123456789ABCDEF" for c in hh) or int(hh, 16) != checksum(body):
        return "bad_checksum"
    words = body.decode("ascii").split()
    if not words:
        return "empty"
    return Message(words[0], tuple(words[1:]))


@dataclass
class LineParser:
    """Incremental parser: feed it any bytes, get the good messages back.

    Partial lines are kept until their terminator arrives; lines over ``MAX_LINE`` bytes are
    discarded through the next ``\\n``. It never raises on input.
    """

    stats: ParserStats = field(default_factory=ParserStats)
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
                result = decode_line(bytes(self._buf))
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

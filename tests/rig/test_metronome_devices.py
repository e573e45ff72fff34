"""The independent protocol-v1 device models: transports' timing, protocol, clock truth."""

from __future__ import annotations

import time

import numpy as np
import pytest
import serial

from visemecap.simulators.metronome_transports import (
    FifoLatency,
    PtyTransport,
    UartTransport,
    UsbTransport,
)
from visemecap.simulators.protocol_metronome import ProtocolMetronome, checksum, frame


def test_fifo_latency_keeps_order_within_its_range():
    lat = FifoLatency(0.1, 5.0)
    sent = np.arange(0, 200_000_000, 300_000)  # a line every 0.3 ms: most must queue
    got = np.array([lat.delay(int(t)) for t in sent])
    assert np.all(np.diff(got) >= 0)
    assert np.all(got - sent >= 100_000)
    assert np.all(got - sent <= 5_000_000)  # waiting behind an earlier line never adds more
    assert np.sum(np.diff(got) == 0) > 100  # many lines queued behind a slow one


def test_uart_adds_ten_bits_per_byte_serially():
    t = UartTransport(baud=100_000, latency_ms=(0.0, 0.0))  # 100 µs per byte
    assert t.to_device(0, 8) == 800_000
    assert t.to_device(0, 8) == 1_600_000  # behind the first line on the wire
    assert t.to_host(5_000_000, 19) == 6_900_000
    assert t.usb_ids == (0x0403, 0x6001)


def test_usb_moves_data_on_1ms_frames_only():
    t = UsbTransport(latency_ms=(0.0, 0.0), seed=3)
    for x in (0, 1, 999_999, 1_000_000, 12_345_678):
        d = t.to_device(x, 8)
        assert x <= d < x + 1_000_000 and (d - t.phase_ns) % 1_000_000 == 0
    assert t.usb_ids == (0x2341, 0x8036)
    assert PtyTransport().usb_ids is None


def test_frame_and_checksum_follow_the_protocol_text():
    assert frame("TIME") == b"TIME*15\n"  # the example of docs/metronome.md
    assert checksum(b"HELLO") == "42"


def _ask(port: serial.Serial, body: str, word: str, timeout_s: float = 1.0):
    """Send a line, return (send_ns, recv_ns, reply body) of the first reply starting with
    ``word`` (other lines, garbage included, are skipped)."""
    send = time.monotonic_ns()
    port.write(frame(body))
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = port.readline()
        recv = time.monotonic_ns()
        if line.endswith(b"\n") and b"*" in line:
            b, hh = line[:-1].rsplit(b"*", 1)
            if checksum(b) == hh.decode(errors="replace") and b.startswith(word.encode()):
                return send, recv, b.decode()
    raise AssertionError(f"no {word} reply to {body}")


@pytest.mark.parametrize("kind", ["pty", "uart", "usb"])
def test_time_stamps_lie_inside_the_round_trip_minus_the_wire(kind):
    """Against the model's exact clock: each TIME reading's host instant is after the send
    plus the request's wire time and before the receive minus the reply's."""
    baud = 115200
    start = 2**32 - 60_000  # wraps 60 ms in
    with ProtocolMetronome(
        kind, ppm=3000, start_us=start, garbage_per_s=50, corrupt_rate=0.0, seed=2
    ) as dev:
        port = serial.Serial(dev.port, timeout=0.2)
        readings = []
        for _ in range(40):
            send, recv, body = _ask(port, "TIME", "TIME")
            raw = int(body.split()[1])
            readings.append(raw)
            unwrapped = raw if raw >= start else raw + 2**32
            at = dev.host_ns_of(unwrapped)
            w_out = 8 * 10e9 / baud if kind == "uart" else 0
            w_in = (len(body) + 4) * 10e9 / baud if kind == "uart" else 0
            assert send + w_out - 1000 <= at <= recv - w_in + 1000
            assert at - send >= 100_000  # the latency's floor
        port.close()
    assert min(readings) < 60_000 and max(readings) >= start  # the counter wrapped
    assert dev.stats["garbage"] > 0


def test_protocol_replies_beats_and_truth():
    with ProtocolMetronome("pty", ppm=-10_000, latency_ms=(0.1, 0.5), garbage_per_s=0) as dev:
        port = serial.Serial(dev.port, timeout=0.2)
        assert _ask(port, "HELLO", "HELLO")[2].startswith("HELLO metronome 1 ")
        assert _ask(port, "TEMPO 10", "ERR")[2] == "ERR ARG 10"
        assert _ask(port, "FOO", "ERR")[2] == "ERR UNKNOWN FOO"
        port.write(b"TIME*00\n")  # a wrong checksum is dropped, never answered
        assert _ask(port, "TEMPO 600", "OK")[2] == "OK TEMPO 600"
        t_start = int(_ask(port, "START", "OK")[2].split()[2])
        beats = [_ask(port, "", "BEAT")[2] for _ in range(5)]  # "" is junk, just read
        _ask(port, "STOP", "OK")
        port.close()
    ns = [int(b.split()[1]) for b in beats]
    ts = [int(b.split()[2]) for b in beats]
    assert ns == list(range(5))
    assert ts[0] == t_start + 20_000 and np.all(np.diff(ts) == 100_000)
    assert dev.stats["dropped_in"] >= 1
    for b in dev.truth[:5]:  # the truth is the host instant of the beat's device time
        assert dev.unwrapped_at(b.host_ns) == b.device_us_unwrapped
        assert dev.unwrapped_at(b.host_ns - 1) == b.device_us_unwrapped - 1
    # -1 %: 100,000 device µs take 101,010 host µs
    d = np.diff([b.host_ns for b in dev.truth[:5]])
    assert np.all(np.abs(d - 100_000_000 / 0.99) <= 2)


def test_latency_relay_delays_whole_lines_and_announces_ids():
    from visemecap.rig.metronome.transport import resolve_transport
    from visemecap.simulators.latency_relay import LatencyRelay

    with (
        ProtocolMetronome("pty", latency_ms=(0.0, 0.0), garbage_per_s=0, corrupt_rate=0) as dev,
        LatencyRelay(dev.port, latency_ms=(2.0, 3.0), usb_ids=(0x2341, 0x0043)) as relay,
    ):
        assert resolve_transport("auto", relay.port, 115200).baud == pytest.approx(117647, abs=1)
        port = serial.Serial(relay.port, timeout=0.2)
        for _ in range(10):
            send, recv, body = _ask(port, "TIME", "TIME")
            raw = int(body.split()[1])
            at = dev.host_ns_of(raw)
            assert at - send >= 2_000_000 and recv - at >= 2_000_000  # 2-3 ms each way
        assert _ask(port, "HELLO", "HELLO")[2].startswith("HELLO metronome 1")
        port.close()


@pytest.mark.parametrize("kind", ["virtual", "protocol"])
def test_frame_trigger_extension_keeps_the_beats_on_its_pulses(kind):
    """Both Python devices announce FRAMES after HELLO and put the beats on the pulse train
    (300 Hz at 200 spm: 90 pulses a beat)."""
    from visemecap.rig.metronome.link import MetronomeLink
    from visemecap.simulators.metronome import VirtualMetronome

    dev = (
        VirtualMetronome(ppm=150, start_us=2**32 - 1_000_000)
        if kind == "virtual"
        else ProtocolMetronome("pty", ppm=3000, garbage_per_s=0, corrupt_rate=0)
    )
    beats: list = []
    with dev:
        link = MetronomeLink(dev.port, on_beat=beats.append, sync_interval_s=0)
        try:
            link.open()
            assert link.capabilities == {"FRAMES", "CRC16"}
            train = link.set_frames(300)
            assert train.fps == 300 and link.frame_train == train
            link.set_tempo(200)
            link.start()
            deadline = time.monotonic() + 5
            while len(beats) < 4 and time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            link.close()
        with serial.Serial(dev.port, 115200, timeout=0.2) as raw:  # the train runs on
            _ask(raw, "HELLO", "HELLO")  # a new host's HELLO returns the device to XOR8 lines
            assert _ask(raw, "FRAMES 1001", "ERR")[2] == "ERR ARG 1001"
            assert _ask(raw, "FRAMES", "OK FRAMES")[2] == f"OK FRAMES 300 {train.anchor_us % 2**32}"
            assert _ask(raw, "FRAMES 0", "OK FRAMES")[2].startswith("OK FRAMES 0 ")
            assert _ask(raw, "FRAMES", "OK FRAMES")[2].startswith("OK FRAMES 0 ")
    t = np.array([b.device_us_unwrapped for b in beats], dtype=np.int64)
    assert len(t) >= 4 and np.all(np.diff(t) == 300_000)
    assert np.array_equal(train.pulse_us(train.nearest(t)), t)  # every beat is a pulse
    assert t[0] >= train.anchor_us
    if kind == "virtual":
        assert dev.trigger_schedule() is None  # stopped by FRAMES 0


def test_a_plain_v1_device_keeps_working_without_the_frame_trigger():
    from visemecap.errors import DeviceError
    from visemecap.rig.metronome.link import MetronomeLink

    with ProtocolMetronome("pty", garbage_per_s=0, corrupt_rate=0, frames=False) as dev:
        beats: list = []
        link = MetronomeLink(dev.port, on_beat=beats.append, sync_interval_s=0)
        try:
            link.open()
            assert link.capabilities == frozenset() and link.check.name == "XOR8"
            with pytest.raises(DeviceError, match="no frame trigger.*trigger = \"free\""):
                link.set_frames(300)
            link.set_tempo(300)
            link.start()
            deadline = time.monotonic() + 3
            while len(beats) < 3 and time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            link.close()
    assert [b.n for b in beats[:3]] == [0, 1, 2]

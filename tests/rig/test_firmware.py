"""The metronome firmware on a simulated ATmega328P (simavr), driven through the rig's link.

Device-time checks run the chip faster than real time (they need no pacing); host-time checks
run it paced to the wall clock. Without the AVR toolchain these tests skip, saying so, unless
the CI environment variable is set, where a missing toolchain fails them.
"""
from __future__ import annotations

import os
import queue
import time

import numpy as np
import pytest
import serial

from rig.metronome.link import MetronomeLink
from rig.metronome.protocol import LineParser, encode
from simulators.simavr_metronome import build, simavr_metronome, toolchain_missing

pytestmark = pytest.mark.firmware

MOD = 1 << 32
NEAR_WRAP_US = MOD - 20_000_000     # the counter wraps 20 s (device time) after reset
FLASH_US, TRIGGER_US, CLICK_EDGES = 20_000, 1_000, 40
RESOLUTION_US = 1.0                 # the counter's unit; Timer1 ticks are 0.5 µs


@pytest.fixture(scope="session")
def avr_toolchain():
    reason = toolchain_missing()
    if reason:
        if os.environ.get("CI"):
            pytest.fail(f"CI is set and {reason}")
        pytest.skip(reason)


@pytest.fixture(scope="session")
def firmware(avr_toolchain, tmp_path_factory):
    """Builds keyed by START_US: the default one and one that wraps 20 s after reset."""
    root = tmp_path_factory.mktemp("firmware")
    return {s: build(root / f"start-{s}", start_us=s) for s in (0, NEAR_WRAP_US)}


def wrapped_diff(a, b):
    """(a - b) on the 32-bit counter, as a signed number of µs."""
    return (np.asarray(a, dtype=np.int64) - np.asarray(b, dtype=np.int64) + MOD // 2) % MOD - MOD // 2


def get_beats(q: "queue.Queue", n: int, timeout_s: float) -> list:
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise AssertionError(f"only {len(out)} of {n} beats within {timeout_s} s")
        out.append(q.get(timeout=left))
    return out


def drain(q: "queue.Queue") -> list:
    out = []
    while not q.empty():
        out.append(q.get_nowait())
    return out


class RawPort:
    """The pty without the link, for lines the link would never send; framing is the rig's."""

    def __init__(self, path: str):
        self.port = serial.Serial(path, 115200, timeout=0.05)
        self.parser = LineParser()

    def send(self, data: bytes | str) -> None:
        self.port.write(encode(data) if isinstance(data, str) else data)

    def replies(self, quiet_s: float = 0.3, timeout_s: float = 2.0) -> list[str]:
        """Every reply until the line has been quiet for quiet_s."""
        got, last, start = [], time.monotonic(), time.monotonic()
        while time.monotonic() - last < quiet_s and time.monotonic() - start < timeout_s:
            data = self.port.read(256)
            if data:
                last = time.monotonic()
                got += [m.body for m in self.parser.feed(data)]
        return got

    def close(self) -> None:
        self.port.close()


def test_make_prints_flash_and_ram_use_and_writes_intel_hex(firmware):
    fw = firmware[0]
    program, data = fw.size_lines
    assert program.startswith("Program:") and data.startswith("Data:")
    flash, ram = int(program.split()[1]), int(data.split()[1])
    assert 1000 < flash < 32 * 1024 - 512      # fits beside the Uno's 512-byte bootloader
    assert 0 < ram < 1024                      # half of the 328P's 2 KB left for the stack
    lines = fw.hex.read_text().split()
    assert all(line.startswith(":") for line in lines) and lines[-1] == ":00000001FF"


def test_hello_tempo_start_stop_and_time_round_trips_in_real_time(firmware):
    beats: queue.Queue = queue.Queue()
    with simavr_metronome(0, speed=1.0, build_dir=firmware[0].elf.parent) as sim:
        link = MetronomeLink(sim.pty_path, beat_queue=beats, sync_interval_s=0)
        try:
            info = link.open()
            assert (info.protocol, info.firmware) == (1, "avr-1.0")
            samples = []
            for _ in range(10):
                samples.append(link.time_roundtrip())
                time.sleep(0.05)
            dev = np.array([s.device_us for s in samples], dtype=np.int64)
            mid = np.array([(s.host_send_ns + s.host_recv_ns) / 2 for s in samples])
            assert np.all(np.diff(dev) > 0)
            # paced: device µs advance with host time (~1 ms of jitter over ~0.5 s)
            rate = (dev[-1] - dev[0]) / ((mid[-1] - mid[0]) / 1e3)
            assert abs(rate - 1) < 0.01
            assert all(s.rtt_ns < 20e6 for s in samples)

            assert link.set_tempo(300) == 300
            t0 = link.start()
            b = get_beats(beats, 3, timeout_s=3)
            assert [x.n for x in b] == [0, 1, 2]
            assert [x.device_us for x in b] == [t0, t0 + 200_000, t0 + 400_000]
            t_stop = link.stop()
            assert wrapped_diff(t_stop, b[-1].device_us) >= 0
            time.sleep(0.5)                       # 2.5 beat periods: nothing may follow STOP
            late = drain(beats)
            assert all(wrapped_diff(x.device_us, t_stop) <= 0 for x in late)
        finally:
            link.close()


def test_errors_garbage_and_bad_checksums_are_answered_or_dropped_as_v1_says(firmware):
    with simavr_metronome(0, speed=1.0, build_dir=firmware[0].elf.parent) as sim:
        raw = RawPort(sim.pty_path)
        try:
            for body in ("FOO bar", "hello", "TEMPO 29", "TEMPO 601", "TEMPO 12x", "TEMPO",
                         "TEMPO 60 70", "HELLO there", "START now"):
                raw.send(body)
            assert raw.replies() == ["ERR UNKNOWN FOO", "ERR UNKNOWN hello", "ERR ARG 29",
                                     "ERR ARG 601", "ERR ARG 12x", "ERR ARG TEMPO",
                                     "ERR ARG 60", "ERR ARG there", "ERR ARG now"]
            good, lettered = encode("HELLO"), encode("TEMPO 68")    # checksums 42 and 6D
            assert lettered.endswith(b"*6D\n")
            for junk in (b"HELLO*00\n",                         # wrong checksum
                         b"HELLO\n",                            # none
                         lettered[:-3] + lettered[-3:].lower(), # lower-case hex is not v1
                         good.replace(b"L", b"\x00", 1),        # not ASCII
                         b"X" * 65 + good,                      # 65 + line: one over-long line
                         bytes(range(256)) * 2,                 # binary noise with '\n' in it
                         b"\n\r\n   \n"):                       # empty lines
                raw.send(junk)
            raw.send(b"\n")                                     # end whatever the noise left
            assert raw.replies() == []
            raw.send(encode("TIME")[:-1] + b"\r\n")             # CRLF accepted
            raw.send(b"Z" * 64 + b"\n")                         # 64 bytes: long but legal size
            raw.send("HELLO")
            replies = raw.replies()
            assert [r.split()[0] for r in replies] == ["TIME", "HELLO"]
            assert replies[1] == "HELLO metronome 1 avr-1.0"
        finally:
            raw.close()
        # and the rig's link still handshakes on the same line afterwards
        link = MetronomeLink(sim.pty_path, sync_interval_s=0)
        try:
            assert link.open().firmware == "avr-1.0"
        finally:
            link.close()


def test_beats_exact_over_at_least_210_beats_across_the_counter_wrap_with_led_at_each_beat(firmware):
    """TEMPO 570: 60e6/570 = 105263.157... µs, so a per-beat rounding would drift 33 µs."""
    spm, n_beats = 570, 210
    b, syncs = [], []
    with simavr_metronome(NEAR_WRAP_US, speed=8.0,
                          build_dir=firmware[NEAR_WRAP_US].elf.parent) as sim:
        link = MetronomeLink(sim.pty_path, on_beat=b.append, on_sync=syncs.append,
                             sync_interval_s=0.05)
        try:
            link.open()
            link.set_tempo(spm)
            t0 = link.start()
            deadline = time.monotonic() + 20
            while len(b) < n_beats and time.monotonic() < deadline:
                time.sleep(0.01)
            t_stop = link.stop()
            time.sleep(0.05)                 # the last flash ends 20 ms (device) after its beat
        finally:
            link.close()
        led = sim.edges("LED")
        trig = sim.edges("TRIGGER")
        click = sim.edges("CLICK")

    n_beats = len(b)                         # the link goes on receiving until STOP is applied
    assert n_beats >= 210
    n = np.array([x.n for x in b])
    raw = np.array([x.device_us for x in b], dtype=np.int64)
    unwrapped = np.array([x.device_us_unwrapped for x in b], dtype=np.int64)
    assert np.array_equal(n, np.arange(n_beats))
    assert raw[0] == t0 and np.any(np.diff(raw) < 0), "the run must cross the 32-bit wrap"
    assert wrapped_diff(t_stop, raw[-1]) >= 0
    expected = np.round(np.arange(n_beats) * 60e6 / spm).astype(np.int64)
    assert np.array_equal(unwrapped - unwrapped[0], expected)   # exact: 0 µs over 210 beats
    assert np.array_equal(wrapped_diff(raw, t0), expected)

    # TIME round trips across the wrap unwrap to a monotonic device clock
    sync_raw = np.array([s.device_us for s in syncs], dtype=np.int64)
    sync_unw = np.array([s.device_us_unwrapped for s in syncs], dtype=np.int64)
    assert np.any(np.diff(sync_raw) < 0) and np.all(np.diff(sync_unw) > 0)
    assert sync_unw[-1] > MOD

    on = np.array([e.device_us for e in led if e.level == 1])
    off = np.array([e.device_us for e in led if e.level == 0])
    assert len(on) == n_beats and len(off) == n_beats
    lead = wrapped_diff(np.floor(on).astype(np.int64), raw) + (on - np.floor(on))
    assert np.all((lead >= 0) & (lead <= RESOLUTION_US)), lead[(lead < 0) | (lead > 1)]
    assert np.all(np.abs(off - on - FLASH_US) <= RESOLUTION_US)

    t_on = np.array([e.device_us for e in trig if e.level == 1])
    t_off = np.array([e.device_us for e in trig if e.level == 0])
    assert np.all(np.abs(t_on - on) <= RESOLUTION_US)
    assert np.all(np.abs(t_off - t_on - TRIGGER_US) <= RESOLUTION_US)

    c = np.array([e.device_us for e in click])
    assert len(c) == CLICK_EDGES * n_beats
    bursts = c.reshape(n_beats, CLICK_EDGES)
    assert np.all((bursts[:, 0] - on >= 0) & (bursts[:, 0] - on < 10))   # starts with the beat
    period = np.median(np.diff(bursts, axis=1)) * 2
    assert abs(1e6 / period - 3906) < 40                                    # ~3.9 kHz


def test_tempo_change_keeps_the_next_beat_and_start_restarts_numbering(firmware):
    beats: queue.Queue = queue.Queue()
    with simavr_metronome(0, speed=10.0, build_dir=firmware[0].elf.parent) as sim:
        link = MetronomeLink(sim.pty_path, beat_queue=beats, sync_interval_s=0)
        try:
            link.open()
            link.set_tempo(600)
            t0 = link.start()
            first = get_beats(beats, 4, timeout_s=10)
            link.set_tempo(120)
            more = get_beats(beats, 4, timeout_s=10)
            t1 = link.start()                  # while running: a new run from beat 0
            again = get_beats(beats, 2, timeout_s=10)
            t_stop = link.stop()
        finally:
            link.close()

    run = first + more
    assert [x.n for x in run] == list(range(8)) and run[0].device_us == t0
    steps = np.diff([x.device_us_unwrapped for x in run])
    # the beats already due keep the old 100 ms spacing, then 500 ms from one of them on
    k = int(np.argmax(steps == 500_000))
    assert k >= 3 and np.all(steps[:k] == 100_000) and np.all(steps[k:] == 500_000)
    assert [x.n for x in again] == [0, 1] and again[0].device_us == t1
    assert again[1].device_us - again[0].device_us == 500_000     # the tempo carries over
    assert wrapped_diff(t_stop, again[-1].device_us) >= 0


def test_beats_map_to_the_host_instant_the_led_lit_in_real_time(firmware):
    """Paced with a 150 ppm fast crystal: the link's clock map against the harness's truth.

    The rig's map sits ~0.5 ms late here: the device stamps TIME when the 8-byte request
    ends, the 19-byte reply takes 1 ms longer on the wire, and a midpoint splits the
    difference. A loaded host adds rare outliers, so the bounds are on the distribution;
    benchmarks/metronome_sync.py --device simavr measures it properly.
    """
    beats: queue.Queue = queue.Queue()
    with simavr_metronome(0, speed=1.0, ppm=150.0, build_dir=firmware[0].elf.parent) as sim:
        link = MetronomeLink(sim.pty_path, beat_queue=beats, sync_interval_s=0.05)
        try:
            link.open()
            time.sleep(1.0)
            link.set_tempo(600)
            link.start()
            b = get_beats(beats, 25, timeout_s=10)
            drift = link.clock.fit.drift_ppm
        finally:
            link.close()
        truth = {t.device_us_raw: t for t in sim.led_onsets()}
    err_ms = np.array([(x.host_ns - truth[x.device_us].host_ns) / 1e6 for x in b])
    lag_ms = np.array([(truth[x.device_us].host_ns - truth[x.device_us].due_ns) / 1e6 for x in b])
    assert np.median(np.abs(err_ms)) < 1.0 and np.percentile(np.abs(err_ms), 90) < 2.0, err_ms
    assert np.median(lag_ms) < 0.5                      # the simulation kept to the wall clock
    assert abs(drift - 150) < 100, drift

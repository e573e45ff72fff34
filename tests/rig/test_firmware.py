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
from scipy.stats import theilslopes

from visemecap.rig.metronome.link import MetronomeLink
from visemecap.rig.metronome.protocol import CRC16, XOR8, LineParser, encode
from visemecap.simulators.simavr_metronome import (
    build,
    pulse_errors,
    simavr_metronome,
    toolchain_missing,
)

pytestmark = pytest.mark.firmware

MOD = 1 << 32
NEAR_WRAP_US = MOD - 16_000_000  # the counter wraps 16 s (device time) after reset
FLASH_US, TRIGGER_US, CLICK_EDGES = 20_000, 1_000, 40
RESOLUTION_US = 1.0  # the counter's unit; Timer1 ticks are 0.5 µs


@pytest.fixture(scope="session")
def avr_toolchain():
    reason = toolchain_missing()
    if reason:
        if os.environ.get("CI"):
            pytest.fail(f"CI is set and {reason}")
        pytest.skip(reason)


@pytest.fixture(scope="session")
def firmware(avr_toolchain, tmp_path_factory):
    """Builds keyed by START_US: the default one and one that wraps 16 s after reset."""
    root = tmp_path_factory.mktemp("firmware")
    return {s: build(root / f"start-{s}", start_us=s) for s in (0, NEAR_WRAP_US)}


def wrapped_diff(a, b):
    """(a - b) on the 32-bit counter, as a signed number of µs."""
    return (
        np.asarray(a, dtype=np.int64) - np.asarray(b, dtype=np.int64) + MOD // 2
    ) % MOD - MOD // 2


def get_beats(q: queue.Queue, n: int, timeout_s: float) -> list:
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise AssertionError(f"only {len(out)} of {n} beats within {timeout_s} s")
        out.append(q.get(timeout=left))
    return out


def wait_until(condition, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s")
        time.sleep(0.005)


def drain(q: queue.Queue) -> list:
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
        return [m.body for m in self.messages(quiet_s, timeout_s)]

    def messages(self, quiet_s: float = 0.3, timeout_s: float = 2.0) -> list:
        """Every reply (a Message, with the check it carried) until quiet for quiet_s."""
        got, last, start = [], time.monotonic(), time.monotonic()
        while time.monotonic() - last < quiet_s and time.monotonic() - start < timeout_s:
            data = self.port.read(256)
            if data:
                last = time.monotonic()
                got += self.parser.feed(data)
        return got

    def close(self) -> None:
        self.port.close()


def test_make_prints_flash_and_ram_use_and_writes_intel_hex(firmware):
    fw = firmware[0]
    program, data = fw.size_lines
    assert program.startswith("Program:") and data.startswith("Data:")
    flash, ram = int(program.split()[1]), int(data.split()[1])
    assert 1000 < flash < 32 * 1024 - 512  # fits beside the Uno's 512-byte bootloader
    assert 0 < ram < 1024  # half of the 328P's 2 KB left for the stack
    lines = fw.hex.read_text().split()
    assert all(line.startswith(":") for line in lines) and lines[-1] == ":00000001FF"


def test_hello_tempo_start_stop_and_time_round_trips_in_real_time(firmware, tmp_path):
    beats: queue.Queue = queue.Queue()
    with simavr_metronome(0, speed=1.0, build_dir=firmware[0].elf.parent, workdir=tmp_path) as sim:
        link = MetronomeLink(sim.pty_path, beat_queue=beats, sync_interval_s=0)
        try:
            info = link.open()
            assert (info.protocol, info.firmware) == (1, "avr-1.2")
            samples = []
            for _ in range(10):
                samples.append(link.time_roundtrip())
                time.sleep(0.05)
            dev = np.array([s.device_us for s in samples], dtype=np.int64)
            assert np.all(np.diff(dev) > 0)
            # paced: the device µs elapsed between two TIME stamps lie between the host
            # instants that bracket them, whatever the latency (+1 ms for pacing lag)
            first, last = samples[0], samples[-1]
            elapsed_us = last.device_us - first.device_us
            assert (last.host_send_ns - first.host_recv_ns) / 1e3 - 1000 <= elapsed_us
            assert elapsed_us <= (last.host_recv_ns - first.host_send_ns) / 1e3 + 1000

            assert link.set_tempo(300) == 300
            t0 = link.start()
            b = get_beats(beats, 3, timeout_s=3)
            assert [x.n for x in b] == [0, 1, 2]
            assert [x.device_us for x in b] == [t0, t0 + 200_000, t0 + 400_000]
            t_stop = link.stop()
            assert wrapped_diff(t_stop, b[-1].device_us) >= 0
            time.sleep(0.5)  # 2.5 beat periods: nothing may follow STOP
            late = drain(beats)
            assert all(wrapped_diff(x.device_us, t_stop) <= 0 for x in late)
        finally:
            link.close()


def test_errors_answered_and_garbage_dropped_and_counted_as_v1_says(firmware, tmp_path):
    with simavr_metronome(0, speed=1.0, build_dir=firmware[0].elf.parent, workdir=tmp_path) as sim:
        raw = RawPort(sim.pty_path)
        try:
            for body in (
                "FOO bar",
                "hello",
                "TEMPO 29",
                "TEMPO 601",
                "TEMPO 12x",
                "TEMPO",
                "TEMPO 60 70",
                "HELLO there",
                "START now",
            ):
                raw.send(body)
            assert raw.replies() == [
                "ERR UNKNOWN FOO",
                "ERR UNKNOWN hello",
                "ERR ARG 29",
                "ERR ARG 601",
                "ERR ARG 12x",
                "ERR ARG TEMPO",
                "ERR ARG 60",
                "ERR ARG there",
                "ERR ARG now",
            ]
            good, lettered = encode("HELLO"), encode("TEMPO 68")  # checksums 42 and 6D
            assert lettered.endswith(b"*6D\n")
            for junk in (
                b"HELLO*00\n",  # wrong checksum
                b"HELLO\n",  # none
                lettered[:-3] + lettered[-3:].lower(),  # lower-case hex is not v1
                good.replace(b"L", b"\x00", 1),  # not ASCII
                b"X" * 65 + good,  # 65 + line: one over-long line
                bytes(range(256)) * 2,  # binary noise with '\n' in it
                b"\n\r\n   \n",
            ):  # empty lines
                raw.send(junk)
            raw.send(b"\n")  # end whatever the noise left
            assert raw.replies() == []
            raw.send(encode("TIME")[:-1] + b"\r\n")  # CRLF accepted
            raw.send(b"Z" * 64 + b"\n")  # 64 bytes: long but legal size
            raw.send("HELLO")
            replies = raw.replies()
            assert [r.split()[0] for r in replies] == ["TIME", "HELLO"]
            assert replies[1] == "HELLO metronome 1 avr-1.2"
        finally:
            raw.close()
        # and the rig's link still handshakes on the same line afterwards
        link = MetronomeLink(sim.pty_path, sync_interval_s=0, burst=3)
        try:
            assert link.open().firmware == "avr-1.2"
        finally:
            link.close()
    # the firmware counted every line it dropped, each in its own counter (read from its RAM)
    stats = dict(sim.device_stats or {})
    good = stats.pop("good", -1)
    assert stats == {
        "bad_checksum": 2,  # *00, lower-case hex
        "missing_checksum": 2,  # HELLO without *HH, the 64 Z's
        "too_long": 3,  # the X*65 line, two noise segments
        "not_ascii": 2,  # HE\0LO, the first noise segment
        "empty": 3,
        "weak_checksum": 0,
        "rx_overruns": 0,
        "beats_missed": 0,
    }
    # 9 ERR lines, TIME, HELLO, then the link: HELLO (a retry if a reply was slow) + 3 TIME
    assert good >= 9 + 2 + 1 + 3


def test_crc16_extension_switches_both_directions_and_hello_returns_to_xor8(firmware, tmp_path):
    """CAPS names CRC16; CRC16 ON (itself CRC16-framed) is answered by the first CRC16 line;
    then XOR8 lines are dropped (counted weak) but HELLO, which returns to XOR8; the link
    negotiates it and runs its beats on CRC16 lines."""
    with simavr_metronome(0, speed=1.0, build_dir=firmware[0].elf.parent, workdir=tmp_path) as sim:
        raw = RawPort(sim.pty_path)
        try:
            raw.send("CAPS")
            assert [(m.body, m.check) for m in raw.messages()] == [("CAPS FRAMES CRC16", XOR8)]
            raw.send(encode("CRC16 OFF", CRC16))
            raw.send(encode("CRC16 ON", CRC16))
            got = raw.messages()
            assert [(m.body, m.check) for m in got] == [
                ("ERR ARG OFF", XOR8),
                ("OK CRC16 ON", CRC16),
            ]
            raw.send("TIME")  # XOR8: dropped
            raw.send(encode("TIME", CRC16))
            raw.send(encode("CRC16 ON", CRC16))  # a repeat (its reply lost) is understood
            got = raw.messages()
            assert [(m.word, m.check) for m in got] == [("TIME", CRC16), ("OK", CRC16)]
            raw.send("HELLO")  # XOR8 HELLO: accepted, back to XOR8
            raw.send("TIME")
            got = raw.messages()
            assert [(m.word, m.check) for m in got] == [("HELLO", XOR8), ("TIME", XOR8)]
        finally:
            raw.close()
        beats: queue.Queue = queue.Queue()
        link = MetronomeLink(sim.pty_path, beat_queue=beats, sync_interval_s=0, burst=3)
        try:
            link.open()
            assert "CRC16" in link.capabilities and link.check is CRC16
            link.set_tempo(600)
            link.start()
            got = get_beats(beats, 4, 10.0)
            link.stop()
        finally:
            link.close()
        assert [b.n for b in got] == [0, 1, 2, 3] and link.parser.stats.bad == 0
    stats = sim.device_stats or {}
    assert stats.get("weak_checksum") == 1 and stats.get("bad_checksum") == 0


def test_beats_exact_over_210_beats_across_the_wrap_with_led_at_each_beat(firmware, tmp_path):
    """TEMPO 570: 60e6/570 = 105263.157... µs, so a per-beat rounding would drift 33 µs."""
    spm, n_beats = 570, 210
    b, syncs = [], []
    # 4x real time: START comes well before the wrap even on a loaded machine (it has 4 s)
    with simavr_metronome(
        NEAR_WRAP_US, speed=4.0, build_dir=firmware[NEAR_WRAP_US].elf.parent, workdir=tmp_path
    ) as sim:
        link = MetronomeLink(
            sim.pty_path, on_beat=b.append, on_sync=syncs.append, sync_interval_s=0.05
        )
        try:
            link.open()
            link.set_tempo(spm)
            t0 = link.start()
            deadline = time.monotonic() + 20
            while len(b) < n_beats and time.monotonic() < deadline:
                time.sleep(0.01)
            t_stop = link.stop()
            time.sleep(0.05)  # the last flash ends 20 ms (device) after its beat
        finally:
            link.close()
    led, trig, click = (sim.edges(pin) for pin in ("LED", "TRIGGER", "CLICK"))  # whole run

    n_beats = len(b)  # the link goes on receiving until STOP is applied
    assert n_beats >= 210
    n = np.array([x.n for x in b])
    raw = np.array([x.device_us for x in b], dtype=np.int64)
    unwrapped = np.array([x.device_us_unwrapped for x in b], dtype=np.int64)
    assert np.array_equal(n, np.arange(n_beats))
    assert raw[0] == t0 and np.any(np.diff(raw) < 0), "the run must cross the 32-bit wrap"
    assert wrapped_diff(t_stop, raw[-1]) >= 0
    expected = np.round(np.arange(n_beats) * 60e6 / spm).astype(np.int64)
    assert np.array_equal(unwrapped - unwrapped[0], expected)  # exact: 0 µs over 210 beats
    assert np.array_equal(wrapped_diff(raw, t0), expected)

    # TIME round trips across the wrap unwrap to a monotonic device clock
    sync_raw = np.array([s.device_us for s in syncs], dtype=np.int64)
    sync_unw = np.array([s.device_us_unwrapped for s in syncs], dtype=np.int64)
    assert np.any(np.diff(sync_raw) < 0) and np.all(np.diff(sync_unw) > 0)
    assert sync_unw[-1] > MOD

    on = np.array([e.device_us for e in led if e.level == 1])
    off = np.array([e.device_us for e in led if e.level == 0])
    unmatched = [u for u in np.round(on - 0.5).astype(np.int64) % MOD if u not in set(raw)]
    assert len(on) == n_beats and len(off) == n_beats, (
        f"LED edges without a BEAT: {unmatched}; t0 {t0}, stop {t_stop}, last {raw[-2:]}, "
        f"pty bytes lost {sim.bytes_lost}, link parser {link.parser.stats.as_dict()}, "
        f"device {sim.device_stats}"
    )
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
    assert np.all((bursts[:, 0] - on >= 0) & (bursts[:, 0] - on < 10))  # starts with the beat
    period = np.median(np.diff(bursts, axis=1)) * 2
    assert abs(1e6 / period - 3906) < 40  # ~3.9 kHz


def test_tempo_change_keeps_the_next_beat_and_start_restarts_numbering(firmware, tmp_path):
    run: list = []
    with simavr_metronome(0, speed=10.0, build_dir=firmware[0].elf.parent, workdir=tmp_path) as sim:
        link = MetronomeLink(sim.pty_path, on_beat=run.append, sync_interval_s=0)
        try:
            link.open()
            link.set_tempo(600)
            t0 = link.start()
            wait_until(lambda: len(run) >= 4)
            # beats received before TEMPO is sent were surely made at the old tempo; the ones
            # that arrive while the reply is on its way depend on how busy the host is
            n_before = len(run)
            link.set_tempo(120)
            n_at_change = len(run)
            wait_until(lambda: len(run) >= n_at_change + 3)
            t1 = link.start()  # while running: a new run from beat 0
            wait_until(lambda: any(x.device_us == t1 for x in run))
            wait_until(lambda: run[-1].device_us != t1)
            t_stop = link.stop()
        finally:
            link.close()

    restart = next(i for i, x in enumerate(run) if x.device_us == t1)
    first, again = run[:restart], run[restart:]
    assert [x.n for x in first] == list(range(len(first))) and first[0].device_us == t0
    steps = np.diff([x.device_us_unwrapped for x in first])
    # beats already due keep the old 100 ms spacing, then 500 ms from one of them on
    k = int(np.argmax(steps == 500_000))
    assert steps[k] == 500_000 and k >= n_before - 1
    assert np.all(steps[:k] == 100_000) and np.all(steps[k:] == 500_000)
    assert [x.n for x in again] == list(range(len(again))) and len(again) >= 2
    assert np.all(np.diff([x.device_us_unwrapped for x in again]) == 500_000)  # tempo kept
    assert wrapped_diff(t_stop, again[-1].device_us) >= 0


def test_beats_map_to_the_host_instant_the_led_lit_in_real_time(firmware, tmp_path):
    """Paced with a 150 ppm fast crystal: the harness's truth, the wire and the link's map.

    The rig's map sits ~0.5 ms late here: the device stamps TIME when the 8-byte request
    ends, the 19-byte reply takes 1 ms longer on the wire, and a midpoint splits the
    difference. benchmarks/metronome_sync.py --device simavr measures it over minutes; here
    the bounds are loose enough for a loaded machine.
    """
    b: list = []
    with simavr_metronome(
        0, speed=1.0, ppm=150.0, build_dir=firmware[0].elf.parent, workdir=tmp_path
    ) as sim:
        link = MetronomeLink(sim.pty_path, on_beat=b.append, sync_interval_s=0.05)
        try:
            link.open()
            time.sleep(1.0)
            link.set_tempo(600)
            link.start()
            wait_until(lambda: len(b) >= 30)
        finally:
            link.close()
        truth = {t.device_us_raw: t for t in sim.led_onsets()}
    matched = [(x, truth[x.device_us]) for x in b]
    assert len(matched) == len(b) >= 30
    # causality: no BEAT line reaches the host before its LED lit plus its own wire time
    wire_ns = np.array(
        [len(encode(f"BEAT {x.n} {x.device_us}")) * 10 / 117647 * 1e9 for x, _ in matched]
    )
    early_ns = np.array([t.due_ns - x.recv_ns for x, t in matched]) + wire_ns
    assert np.all(early_ns < 50_000), early_ns
    # the pacing follows the simulated crystal: host time per device µs = 1 / (1 + 150e-6)
    dev_us = np.array([t.device_us for _, t in matched])
    seen_ns = np.array([t.host_ns for _, t in matched], dtype=np.float64)
    slope = theilslopes(seen_ns, dev_us)[0]  # ns per device µs, robust to a late edge
    assert abs((1000 / slope - 1) * 1e6 - 150) < 30
    # the link maps beats to within a couple of ms of the true instant
    err_ms = np.array([(x.host_ns - t.due_ns) / 1e6 for x, t in matched])
    assert np.median(np.abs(err_ms)) < 1.5, err_ms


def test_frame_trigger_pulses_on_schedule_with_the_beats_on_pulses(firmware, tmp_path):
    """FRAMES 300 at 200 spm (90 pulses a beat) across the counter wrap, TEMPO 150 while
    running, a 7 Hz train (pulses further apart than one Timer1 period), 1000 Hz, then off:
    every TRIGGER edge against the announced schedule, measured in CPU cycles."""
    beats: list = []
    with simavr_metronome(
        NEAR_WRAP_US, speed=4.0, build_dir=firmware[NEAR_WRAP_US].elf.parent, workdir=tmp_path
    ) as sim:
        link = MetronomeLink(sim.pty_path, on_beat=beats.append, sync_interval_s=0)
        try:
            info = link.open()
            assert info.firmware == "avr-1.2" and "FRAMES" in link.capabilities
            fast = link.set_frames(300)
            link.set_tempo(200)
            t0 = link.start()
            wait_until(lambda: beats and beats[-1].device_us_unwrapped > MOD + 1_000_000, 30)
            link.set_tempo(150)  # 60 * 300 / 150 = 120 pulses a beat: still on pulses
            n_150 = len(beats)
            wait_until(lambda: len(beats) >= n_150 + 4)

            def beats_past(t_us):  # by device time: lines may arrive late on a busy host
                return lambda: beats and beats[-1].device_us_unwrapped > t_us

            slow = link.set_frames(7)  # anchored on the next beat
            wait_until(beats_past(slow.anchor_us + 4 * 400_000), 30)
            rapid = link.set_frames(1000)
            wait_until(beats_past(rapid.anchor_us + 2 * 400_000), 30)
            assert link.set_frames(0) is None
            off = link.frames_changed_us  # when the train stopped
            wait_until(beats_past(off + 3 * 400_000), 30)
            link.stop()
            time.sleep(0.05)
        finally:
            link.close()
    rise, fall = sim.trigger_edges()
    assert len(rise) == len(fall) and np.all(fall > rise)
    width = fall - rise
    beat_us = np.array([b.device_us_unwrapped for b in beats], dtype=np.int64)

    def segment(lo, hi):
        return (rise >= lo - 1) & (rise < hi)

    jitter = []
    for train, lo, hi, pulse_us, whole in (
        (fast, fast.anchor_us, slow.anchor_us, 1000, True),  # 90 and 120 pulses a beat
        (slow, slow.anchor_us, rapid.anchor_us, 1000, False),  # 60 * 7 / 150: not whole
        (rapid, rapid.anchor_us, off, 500, True),
    ):
        sel = segment(lo, hi)
        k, err = pulse_errors(rise[sel], train)
        # no pulse missing or extra: 0, 1, 2, ... from the anchor on
        gaps = np.nonzero(np.diff(k) != 1)[0]
        assert k[0] == 0 and len(gaps) == 0, (train, k[gaps], k[gaps + 1], rise[sel][gaps])
        # the compare unit's edge on its tick: jitter within 2 µs (simavr: a few cycles)
        assert np.max(np.abs(err)) <= 2.0, (train, np.max(np.abs(err)))
        assert np.all(np.abs(width[sel] - pulse_us) <= RESOLUTION_US)
        jitter.append(err)
        on_train = beat_us[(beat_us >= lo) & (beat_us < hi)]
        assert len(on_train) >= 2
        on_pulse = on_train == train.pulse_us(train.nearest(on_train))
        assert on_pulse[0] and (on_pulse.all() or not whole)  # the anchor, then every beat
    assert beats[0].n == 0 and beats[0].device_us == t0  # START: beat 0 on a pulse
    assert beat_us[0] == fast.pulse_us(fast.nearest(beat_us[0])) and beat_us[0] > fast.anchor_us
    assert rise[segment(fast.anchor_us, slow.anchor_us)].max() > MOD  # across the wrap
    assert slow.anchor_us in set(beat_us) and rapid.anchor_us in set(beat_us)
    # off: back to one 1 ms pulse at each beat
    after = rise >= off
    beat_after = beat_us[beat_us > off]
    assert len(beat_after) >= 3
    assert np.array_equal(np.round(rise[after] - 0.5).astype(np.int64), beat_after)
    assert np.all(np.abs(width[after] - TRIGGER_US) <= RESOLUTION_US)
    # nothing stray: every rising edge is a pulse of a train or a beat's
    assert len(rise) == sum(len(j) for j in jitter) + len(beat_after)

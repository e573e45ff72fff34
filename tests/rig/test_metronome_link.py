"""MetronomeLink against the virtual metronome over real pseudo-terminals."""

import os
import queue
import subprocess
import sys
import time

import numpy as np
import pytest
import serial

from visemecap.errors import DeviceError
from visemecap.rig.metronome.clock import fit_band, fit_clock
from visemecap.rig.metronome.link import MetronomeLink
from visemecap.rig.metronome.protocol import COUNTER_MOD, LineParser, encode
from visemecap.simulators.metronome import VirtualMetronome


def wait_for(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def raw_exchange(port, body):
    """Send one line on a plain pyserial port and return the first checked reply."""
    p = LineParser()
    with serial.Serial(port, 115200, timeout=0.2) as s:
        s.write(encode(body))
        end = time.monotonic() + 2
        while time.monotonic() < end:
            for m in p.feed(s.read(64)):
                if m.word != "BEAT":
                    return m.body
    return None


def test_every_command_answers_as_protocol_v1_says():
    with VirtualMetronome(jitter_ms=(0.1, 0.5)) as sim:
        assert raw_exchange(sim.port, "HELLO") == "HELLO metronome 1 sim-1.0"
        assert raw_exchange(sim.port, "TEMPO 700") == "ERR ARG 700"
        assert raw_exchange(sim.port, "TEMPO x") == "ERR ARG x"
        assert raw_exchange(sim.port, "JUMP") == "ERR UNKNOWN JUMP"
        beats = queue.Queue()
        with MetronomeLink(sim.port, beat_queue=beats, sync_interval_s=0.1) as link:
            assert link.info.protocol == 1 and link.info.firmware == "sim-1.0"
            assert link.set_tempo(600) == 600
            with pytest.raises(DeviceError):
                link.set_tempo(601)
            t0 = link.start()
            got = [beats.get(timeout=2) for _ in range(5)]
            t1 = link.stop()
            s = link.time_roundtrip()
        assert [b.n for b in got] == [0, 1, 2, 3, 4]
        assert got[0].device_us == t0
        assert np.all(np.diff([b.device_us_unwrapped for b in got]) == 100_000)  # 600 spm
        assert t1 > t0 and s.host_recv_ns >= s.host_send_ns
        assert "TEMPO 600" in sim.received and "STOP" in sim.received


def test_beats_unwrap_across_the_32_bit_wrap():
    beats = []
    with VirtualMetronome(start_us=COUNTER_MOD - 700_000, jitter_ms=(0.1, 1.0)) as sim:
        with MetronomeLink(sim.port, on_beat=beats.append) as link:
            link.set_tempo(600)
            link.start()
            assert wait_for(lambda: len(beats) >= 12)
    d = np.array([b.device_us_unwrapped for b in beats], dtype=np.int64)
    assert d[0] < COUNTER_MOD < d[-1]
    assert np.all(np.diff(d) == 100_000)
    assert all(b.device_us == b.device_us_unwrapped % COUNTER_MOD for b in beats)


def test_clock_map_recovers_drift_and_offset_against_simulator_truth():
    """Tolerances: 8 s of 20 Hz round trips with 0.1-5 ms jitter pin the drift to about
    ±40 ppm (1 sigma over synthetic trials), so |drift error| < 80 ppm; every beat within
    1 ms of its true host instant, median under 0.4 ms. (The 10-minute figure, with a full
    window, is the benchmark's.)"""
    ppm = 150.0
    beats = []
    with VirtualMetronome(ppm=ppm, start_us=COUNTER_MOD - 3_000_000, seed=3) as sim:
        with MetronomeLink(sim.port, on_beat=beats.append, sync_interval_s=0.05) as link:
            time.sleep(4.0)
            link.set_tempo(600)
            link.start()
            time.sleep(4.0)
            link.stop()
            fit = link.clock.fit
        truth = {b.device_us_unwrapped: b.host_ns for b in sim.truth}
        probe = sim.device_us_unwrapped(time.monotonic_ns())
        assert abs(fit.to_host_ns(probe) - sim.device_to_host_ns(probe)) < 1_000_000
    assert abs(fit.drift_ppm - ppm) < 80.0
    err = np.array([abs(b.host_ns - truth[b.device_us_unwrapped]) for b in beats]) / 1e6
    assert len(err) >= 35 and err.max() < 1.0 and np.median(err) < 0.4


def test_estimators_recover_a_known_line_from_synthetic_round_trips():
    rng = np.random.default_rng(1)
    t = np.arange(200) * 0.2e9
    d1, d2 = rng.uniform(0.1e6, 5e6, (2, 200))
    true_offset, ppm = 123_456_789_000, 150.0
    dev_us = np.floor((t + d1) * (1 + ppm * 1e-6) / 1000).astype(np.int64)
    send, recv = (true_offset + t).astype(np.int64), (true_offset + t + d1 + d2).astype(np.int64)
    probe = dev_us[-1] + 500_000
    truth = true_offset + probe * 1000 / (1 + ppm * 1e-6)
    band, lsq = fit_band(send, recv, dev_us), fit_clock(send, recv, dev_us, keep=30)
    assert abs(band.drift_ppm - ppm) < 5 and abs(band.to_host_ns(probe) - truth) < 200_000
    assert abs(lsq.drift_ppm - ppm) < 15 and abs(lsq.to_host_ns(probe) - truth) < 1_000_000
    # three stale replies (readings 300 ms older than their request, on fast round trips)
    stale = dev_us.copy()
    stale[[50, 120, 180]] -= 300_000
    recv2 = recv.copy()
    recv2[[50, 120, 180]] = send[[50, 120, 180]] + 200_000
    robust = fit_band(send, recv2, stale)
    assert abs(robust.drift_ppm - ppm) < 5 and abs(robust.to_host_ns(probe) - truth) < 200_000


def test_unplug_and_replug_is_a_recorded_gap_and_beats_resume(tmp_path):
    events, beats = [], []
    link_path = str(tmp_path / "ttyMETRO")
    with VirtualMetronome(link_path=link_path, boot_s=0.2, jitter_ms=(0.1, 1.0)) as sim:
        link = MetronomeLink(
            link_path,
            on_beat=beats.append,
            sync_interval_s=0.05,
            on_event=lambda k, t, m: events.append((k, t)),
        )
        link.open()
        link.set_tempo(600)
        link.start()
        assert wait_for(lambda: len(beats) >= 3)
        sim.unplug()
        assert wait_for(lambda: not link.connected)
        time.sleep(0.5)
        n_before = len(beats)
        sim.replug()
        assert wait_for(lambda: link.connected and len(beats) >= n_before + 3, timeout=8)
        link.close()
    assert [k for k, _ in events if k != "metronome-transport"] == [
        "metronome-unplugged",
        "metronome-reset",
        "metronome-reconnected",
    ]
    gap = link.gaps[0]
    assert gap.end_ns - gap.start_ns >= 0.5e9
    after = beats[n_before:]
    assert after[0].n == 0  # the board rebooted
    assert after[0].index == beats[n_before - 1].index + 1  # the link's index continues
    assert after[0].device_us_unwrapped > beats[n_before - 1].device_us_unwrapped
    truth = {(b.epoch, b.device_us_unwrapped % COUNTER_MOD): b.host_ns for b in sim.truth}
    err = [abs(b.host_ns - truth[(1, b.device_us)]) / 1e6 for b in after]
    assert max(err) < 3.0  # a fresh clock map from a 12-round-trip burst


def test_garbage_and_corrupt_lines_are_counted_and_survived():
    beats = []
    with VirtualMetronome(corrupt_rate=0.1, drop_rate=0.05, jitter_ms=(0.1, 1.0), seed=5) as sim:
        link = MetronomeLink(sim.port, on_beat=beats.append, sync_interval_s=0.05)
        link.open()
        link.set_tempo(600)
        link.start()
        sim.inject_line("BEAT one two")  # framed as the device frames (CRC16)
        sim.inject_garbage(b"\x00\xff\xfeNOISE*ZZ\n" + b"B" * 300 + b"\nBEAT 1 x*00\nBEAT*")
        assert wait_for(lambda: len(beats) >= 20)
        s = link.parser.stats
        link.close()
    assert s.not_ascii >= 1 and s.too_long >= 1 and s.bad_checksum >= 2
    assert link.stats.malformed >= 1
    assert sim.corrupted_lines > 0 and s.bad_checksum >= sim.corrupted_lines // 2


def test_hello_is_retried_while_the_board_boots():
    with VirtualMetronome(boot_s=1.0) as sim:
        t = time.monotonic()
        with MetronomeLink(sim.port, hello_timeout_s=4) as link:
            assert link.info.firmware == "sim-1.0"
        assert time.monotonic() - t >= 0.9


def test_no_device_is_a_clear_device_error(tmp_path):
    with pytest.raises(DeviceError, match="cannot open"):
        MetronomeLink(str(tmp_path / "nothing")).open()


def test_module_runs_as_a_process_and_prints_its_pty():
    proc = subprocess.Popen(
        [sys.executable, "-m", "visemecap.simulators.metronome", "--ppm", "50"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        path = proc.stdout.readline().strip()
        assert os.path.exists(path)
        with MetronomeLink(path, sync_interval_s=0) as link:
            assert link.info.firmware == "sim-1.0"
    finally:
        proc.terminate()
        assert proc.wait(timeout=5) == 0


def test_a_reconnect_without_a_board_reset_keeps_the_clock_and_the_unwrapping(tmp_path):
    """The port failed but the device kept counting (e.g. a powered hub): same epoch."""
    events = []
    with VirtualMetronome(jitter_ms=(0.1, 1.0)) as sim:
        link = MetronomeLink(
            sim.port, sync_interval_s=0.05, on_event=lambda k, t, m: events.append(k)
        )
        link.open()
        before = link.time_roundtrip().device_us_unwrapped
        link._lost("test: transient failure")  # what a read error does
        assert wait_for(lambda: link.connected and link.stats.reconnects == 1)
        after = link.time_roundtrip().device_us_unwrapped
        link.close()
    assert [k for k in events if k != "metronome-transport"] == [
        "metronome-unplugged",
        "metronome-reconnected",
    ]
    assert 0 < after - before < 5_000_000  # same epoch, no 2**32 jump


def test_a_device_back_on_xor8_lines_is_negotiated_again():
    from visemecap.rig.metronome.protocol import CRC16, XOR8

    with VirtualMetronome(jitter_ms=(0.1, 0.5)) as sim:
        link = MetronomeLink(sim.port, sync_interval_s=0, reply_timeout_s=0.3)
        link.open()
        try:
            assert link.check is CRC16 and sim.check is CRC16
            sim.check = XOR8  # as if it had taken a HELLO from another host
            assert link.set_tempo(300) == 300  # a timeout, XOR8 lines seen: HELLO, CRC16 ON
            assert link.check is CRC16 and sim.check is CRC16
            assert link.parser.stats.weak_checksum >= 1
        finally:
            link.close()

"""Transport-aware wire time and the clock map's error bound."""

from __future__ import annotations

import numpy as np
import pytest

from visemecap.rig.metronome.clock import ClockMap, SyncSample, fit_band
from visemecap.rig.metronome.link import MetronomeLink, TransportMismatch
from visemecap.rig.metronome.transport import (
    USB_IDS_ENV,
    avr_u2x_baud,
    register_usb_ids,
    resolve_transport,
    usb_ids_of,
)
from visemecap.simulators.protocol_metronome import ProtocolMetronome


def test_the_uno_runs_at_117647_baud():
    assert avr_u2x_baud(115200) == pytest.approx(117647.06, abs=0.01)
    assert avr_u2x_baud(9600) == pytest.approx(9615.38, abs=0.01)
    # the firmware's own divisor (uart.c: F_CPU / (8 * BAUD) - 1 = 16) gives the same rate
    assert 16e6 / (8 * (int(16e6 / (8 * 115200) - 1) + 1)) == avr_u2x_baud(115200)


@pytest.mark.parametrize(
    "ids, kind, baud",
    [
        ((0x2341, 0x0043), "uart", avr_u2x_baud(115200)),  # Uno R3: 16U2 bridge
        ((0x2341, 0x8036), "usb", None),  # Leonardo
        ((0x16C0, 0x0483), "usb", None),  # Teensy
        ((0x2E8A, 0x000A), "usb", None),  # RP2040
        ((0x0403, 0x6001), "uart", 115200.0),  # FTDI
        ((0x1A86, 0x7523), "uart", 115200.0),  # CH340
        ((0x1234, 0x5678), "uart", 115200.0),  # unknown: taken for a bridge
    ],
)
def test_auto_decides_from_the_usb_ids(ids, kind, baud):
    t = resolve_transport("auto", "/dev/ttyACM0", 115200, usb_ids=ids)
    assert (t.kind, t.baud) == (kind, baud)
    assert f"{ids[0]:04x}:{ids[1]:04x}" in t.reason


def test_auto_without_ids_and_explicit_settings():
    assert resolve_transport("auto", "loop://", 115200).kind == "pty"
    assert resolve_transport("auto", "/dev/ttyS0", 57600).baud == 57600.0
    t = resolve_transport("uart", "loop://", 117647)
    assert t.kind == "uart" and t.wire_ns(8) == int(8 * 10 * 1e9 / 117647)
    assert resolve_transport("usb", "/dev/ttyUSB0", 115200).wire_ns(8) == 0
    with pytest.raises(ValueError, match="metronome.transport"):
        resolve_transport("serial", "loop://", 115200)


def test_usb_ids_seam_registry_and_environment(tmp_path, monkeypatch):
    target = tmp_path / "dev"
    target.write_text("")
    alias = tmp_path / "alias"
    alias.symlink_to(target)
    assert usb_ids_of(str(target)) is None
    monkeypatch.setenv(USB_IDS_ENV, f"{target}=2e8a:000a,junk,x=zz:1")
    assert usb_ids_of(str(alias)) == (0x2E8A, 0x000A)  # by the link's real path
    register_usb_ids(str(alias), (0x2341, 0x8036))  # the registry wins over the environment
    try:
        assert usb_ids_of(str(target)) == (0x2341, 0x8036)
    finally:
        register_usb_ids(str(alias), None)
    assert usb_ids_of(str(target)) == (0x2E8A, 0x000A)


def test_models_announce_their_ids_to_auto():
    with ProtocolMetronome("usb", garbage_per_s=0, corrupt_rate=0) as dev:
        assert resolve_transport("auto", dev.port, 115200).kind == "usb"
        assert dev.usb_ids_env() == {USB_IDS_ENV: f"{dev.port}=2341:8036"}
    with ProtocolMetronome("pty", garbage_per_s=0, corrupt_rate=0) as dev:
        assert resolve_transport("auto", dev.port, 115200).kind == "pty"
        assert dev.usb_ids_env() == {}


def test_a_round_trip_faster_than_the_wire_is_refused_when_uart_is_set():
    with ProtocolMetronome("usb", latency_ms=(0.1, 0.5), garbage_per_s=0, corrupt_rate=0) as dev:
        link = MetronomeLink(dev.port, transport="uart", sync_interval_s=0)
        with pytest.raises(TransportMismatch, match='metronome.transport = "usb"'):
            link.open()
        assert not link.locked


def test_auto_drops_a_wire_the_round_trips_contradict():
    """An unknown USB device is taken for a bridge; a native-USB one shows it is not."""
    events = []
    with ProtocolMetronome("usb", latency_ms=(0.1, 0.5), garbage_per_s=0, corrupt_rate=0) as dev:
        link = MetronomeLink(
            dev.port,
            usb_ids=(0x1234, 0x5678),
            sync_interval_s=0,
            on_event=lambda k, t, m: events.append((k, m)),
        )
        link.open()
        assert link.transport.kind == "usb" and link.transport.wire_ns(19) == 0
        for _ in range(5):
            assert link.time_roundtrip().wire_in_ns == 0
        link.close()
    kinds = [k for k, _ in events]
    assert kinds[:2] == ["metronome-transport", "metronome-transport"]
    assert "shorter than" in events[1][1] and "no wire" in events[1][1]


def _round_trips(rng, ppm: float, n: int, span_s: float, lat=(0.1e6, 5e6)):
    """Synthetic TIME round trips on a known line: device µs -> true host ns."""
    dev = np.sort(rng.integers(0, int(span_s * 1e6), n)) + 4_000_000_000
    true = 7e12 + (dev - dev[0]) * 1000.0 / (1 + ppm * 1e-6)
    lo = np.floor(true - rng.uniform(*lat, n)).astype(np.int64)
    hi = np.ceil(true + rng.uniform(*lat, n)).astype(np.int64)
    return lo, hi, dev, lambda d: 7e12 + (d - dev[0]) * 1000.0 / (1 + ppm * 1e-6)


@pytest.mark.parametrize("ppm", [-10_000, -3000, -150, 0, 150, 3000, 10_000])
def test_band_drift_anywhere_in_one_percent_and_the_bound_holds(ppm):
    rng = np.random.default_rng(int(ppm) + 20_000)
    for n, span in ((5, 0.1), (40, 2.0), (400, 60.0)):
        lo, hi, dev, truth = _round_trips(rng, ppm, n, span)
        fit = fit_band(lo, hi, dev)
        x = np.linspace(dev[0] - 1e6, dev[-1] + 5e6, 200)
        err = np.abs(fit.to_host_ns(x) - truth(x))
        assert np.all(err <= fit.bound_ns(x) + 2.0)  # 1 ns rounding each side
    assert fit.drift_ppm == pytest.approx(ppm, abs=2.0)
    assert fit.bound_ns(dev[-1]) < 300_000  # 400 round trips pin it well within 0.3 ms


def test_lock_needs_the_bound_over_the_horizon():
    rng = np.random.default_rng(5)
    lo, hi, dev, _ = _round_trips(rng, 3000, 400, 60.0)
    m = ClockMap(lock_bound_ns=400_000, lock_horizon_s=2.0)
    locked_at = None
    for i, (a, b, d) in enumerate(zip(lo, hi, dev, strict=True)):
        m.add(SyncSample(int(a), int(b), int(d) % 2**32, int(d)))
        assert m.locked == (i + 1 >= m.min_samples and m.bound_ns() <= 400_000)
        if m.locked and locked_at is None:
            locked_at = i
    assert locked_at is not None and locked_at > 8  # a dozen round trips do not pin the slope
    assert m.bound_ns(10.0) > m.bound_ns(2.0) > m.bound_ns(0.0)
    assert ClockMap(method="lsq").bound_ns() == float("inf")


def test_a_lost_reply_to_a_schedule_command_is_retried_once():
    class LosesFirstStopReply(ProtocolMetronome):
        lost = 0

        def _send(self, t_ns, body, corruptible=True):
            if body.startswith("OK STOP") and not self.lost:
                self.lost += 1  # as if its checksum had been hit
                return
            super()._send(t_ns, body, corruptible)

    with LosesFirstStopReply("pty", latency_ms=(0.1, 0.5), garbage_per_s=0, corrupt_rate=0) as d:
        link = MetronomeLink(d.port, sync_interval_s=0)
        link.open()
        link.set_tempo(300)
        link.start()
        assert isinstance(link.stop(), int)
        assert (d.lost, link.stats.timeouts) == (1, 1)
        link.close()

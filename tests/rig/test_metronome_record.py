"""`rig record` against each metronome device model, transport left on "auto".

The device runs in this process behind a real pty (the firmware in simavr in its own); the
rig runs as its own process and learns the device's USB ids from the environment, as it would
from the system for a real board. Every beat the session recorded inside a take must lie
within the clock bound that take stored, which the rig only starts takes under (the lock).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.rig_process import rig_record
from visemecap.rig.session_file import RawSession
from visemecap.simulators.protocol_metronome import ProtocolMetronome

LOCK_BOUND_MS = 0.5

CONFIG = """
[rig]
name = "metronome-{kind}"
simulated = true
[metronome]
port = "{port}"
transport = "auto"
sync_interval_s = 0.2
lock_timeout_s = {lock_timeout}
lock_bound_ms = {bound}
[[cameras]]
name = "left"
uri = "sim:speaker?camera=left&fps=30&prerender=4&seed=1"
track = false
[takes]
count_in_beats = 1
vcv_beats = 2
[recording]
min_free_mb = 1
status_interval_s = 1.0
"""


def record(tmp_path: Path, kind: str, port: str, env: dict, lock_timeout_s: float = 120) -> Path:
    cfg = tmp_path / "rig.toml"
    cfg.write_text(
        CONFIG.format(kind=kind, port=port, bound=LOCK_BOUND_MS, lock_timeout=lock_timeout_s)
    )
    out = tmp_path / "s.h5"
    r = subprocess.run(
        rig_record(
            cfg,
            out,
            "--speed",
            "200",
            "--speaker",
            "test",
            "--plan",
            "vcv",
            "--items",
            "2",
            "--reps",
            "1",
            "--no-prompt",
        ),
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return out


def check_session(out: Path, truth: dict, transport: str, locked: bool = True) -> None:
    """Every take's beats lie within the bound it stored; with ``locked``, that bound is what
    the lock promised; the link chose the expected transport."""
    with RawSession.open(out) as s:
        takes = [t for t in s.takes if t.status == "complete"]
        ev = s.events()
        messages = dict(zip(ev.kind, ev.message, strict=True))
        assert len(takes) == 2
        if locked:
            assert "clock-not-locked" not in ev.kind, messages.get("clock-not-locked")
        assert messages["metronome-transport"].startswith(transport), messages
        n = 0
        for t in takes:
            b = s.take_beats(t.take_id)
            assert len(b.device_us) >= 3
            err = np.array([abs(h - truth[int(d)]) for d, h in zip(b.device_us, b.host_ns)])
            assert t.clock_bound_ns is not None and np.isfinite(t.clock_bound_ns)
            assert np.all(err <= t.clock_bound_ns + 1_000), (err.max(), t.clock_bound_ns)
            if locked:  # the bound may grow a little past the lock's as the take goes on
                assert t.clock_bound_ns <= LOCK_BOUND_MS * 1e6 * 1.5
                assert err.max() <= LOCK_BOUND_MS * 1e6
            n += len(err)
    assert n >= 6


@pytest.mark.parametrize(
    "kind, transport", [("uart", "UART at 115200"), ("usb", "native USB"), ("pty", "no wire")]
)
def test_rig_records_within_the_clock_bound(tmp_path, kind, transport):
    with ProtocolMetronome(kind, ppm=3000, start_us=2**32 - 25_000_000, seed=4) as dev:
        out = record(tmp_path, kind, dev.port, dev.usb_ids_env())
    check_session(out, {b.device_us: b.host_ns for b in dev.truth}, transport)


@pytest.mark.firmware
def test_rig_records_the_firmware_in_simavr_as_an_uno(tmp_path):
    from visemecap.simulators.latency_relay import LatencyRelay
    from visemecap.simulators.simavr_metronome import (
        UNO_USB_IDS,
        simavr_metronome,
        toolchain_missing,
    )

    reason = toolchain_missing()
    if reason:
        if os.environ.get("CI"):
            pytest.fail(f"CI is set and {reason}")
        pytest.skip(reason)

    with (
        simavr_metronome(start_us=2**32 - 25_000_000, ppm=150) as sim,
        LatencyRelay(sim.pty_path, usb_ids=UNO_USB_IDS) as relay,
    ):
        out = record(tmp_path, "simavr", relay.port, relay.usb_ids_env(), lock_timeout_s=40)
        truth = {t.device_us_raw: t.due_ns for t in sim.led_onsets()}
    # a paced simulation of the chip competes for the CPU: on a loaded machine its round
    # trips may never get tight enough to lock within the timeout; the bound still holds
    check_session(out, truth, "UART at 117647", locked=False)

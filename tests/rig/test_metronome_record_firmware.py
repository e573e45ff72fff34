"""`rig record` against the metronome's firmware running in simavr as an Arduino Uno, behind a
latency relay that gives it a USB-serial bridge's ids and delays (see
``tests/rig/test_metronome_record.py`` for the device models)."""

from __future__ import annotations

import os

import pytest

from tests.rig.metronome_recording import check_session, record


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

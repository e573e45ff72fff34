"""`rig record` against each metronome device model, transport left on "auto".

The device runs in this process behind a real pty (the firmware in simavr in its own); the
rig runs as its own process and learns the device's USB ids from the environment, as it would
from the system for a real board. Every beat the session recorded inside a take must lie
within the clock bound that take stored, which the rig only starts takes under (the lock).
"""

from __future__ import annotations

import pytest

from tests.rig.metronome_recording import check_session, record
from visemecap.simulators.protocol_metronome import ProtocolMetronome


@pytest.mark.parametrize(
    "kind, transport", [("uart", "UART at 115200"), ("usb", "native USB"), ("pty", "no wire")]
)
def test_rig_records_within_the_clock_bound(tmp_path, kind, transport):
    with ProtocolMetronome(kind, ppm=3000, start_us=2**32 - 25_000_000, seed=4) as dev:
        out = record(tmp_path, kind, dev.port, dev.usb_ids_env())
    check_session(out, {b.device_us: b.host_ns for b in dev.truth}, transport)

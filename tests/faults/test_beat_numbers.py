"""Takes run on the device's beat numbers, whatever the serial line does to the beats: forged
numbers are rejected and counted, lost beats are gaps, a take lasts its device beats; a device
without the CRC16 extension (XOR8 lines only) works the same."""

from __future__ import annotations

import pytest

from tests.faults.beat_faults import (
    VCV_BEATS,
    items_problems,
    link_stats,
    port_failures,
    record,
    take_problems,
)
from visemecap.rig.session_file import RawSession

REJECTED = ("rejected_repeated", "rejected_backwards", "rejected_off_tempo")


@pytest.mark.parametrize("crc", [True, False], ids=["crc16", "v1-xor8"])
def test_forged_beat_numbers_in_a_take_are_rejected_and_counted(tmp_path, crc):
    run = record(tmp_path, crc=crc, forge=3)
    assert run.returncode == 0, run.log[-3000:]
    assert "Traceback" not in run.log
    with RawSession.open(run.out) as s:
        assert items_problems(s) == [] and take_problems(s) == []
        stats = link_stats(s)
        rejected = sum(int(stats[k]) for k in REJECTED)
        in_takes = sum(t.beats.rejected for t in s.takes)
        if port_failures(s) == 0:
            assert [t.status for t in s.takes] == ["complete", "complete"]
            assert rejected == in_takes == run.forged == 3
        else:  # a port failure (loaded host) loses the bytes of its read, a forged line too
            assert in_takes <= rejected <= run.forged == 3
        assert stats["check"] == ("CRC16" if crc else "XOR8")
        # stored beat numbers are the device's: in order within the run, none forged
        idx = s.beats().index
        assert (idx[1:] > idx[:-1]).all() and idx.max() < 1000


def test_dropped_and_corrupted_lines_leave_gaps_and_takes_of_their_device_beats(tmp_path):
    # 5 % of the device's lines lost and 5 % with a flipped bit, XOR8 lines (the weak check):
    # a take still lasts its 4 device beats; what was lost is stored as gaps
    run = record(tmp_path, crc=False, drop=0.05, corrupt=0.05, seed=11)
    assert run.returncode == 0, run.log[-3000:]
    assert run.sim_stats["dropped"] > 0 and run.sim_stats["corrupted"] > 0
    with RawSession.open(run.out) as s:
        complete = [t for t in s.takes if t.status == "complete"]
        assert items_problems(s) == [] and take_problems(s) == []
        stats = link_stats(s)
        assert int(stats["bad_checksum"]) > 0
        # every number skipped in the stored beats is counted as missing by the link
        idx = s.beats().index
        skipped = int(sum(b - a - 1 for a, b in zip(idx[:-1], idx[1:]) if b > a))
        assert skipped <= int(stats["beats_missing"])
    assert all(t.beats.last_n - t.beats.first_n == VCV_BEATS for t in complete)

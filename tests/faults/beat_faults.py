"""`rig record` against a virtual metronome that forges, drops and corrupts beat lines, and
what the session file says about each take's beats afterwards (tests/faults and
benchmarks/faults.py share these)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from tests.rig.test_daemon_e2e import Rig, write_config
from visemecap.rig.session_file import RawSession
from visemecap.simulators.metronome import VirtualMetronome

SPEED_SPM = 600
PERIOD_NS = 60e9 / SPEED_SPM
VCV_BEATS = 4
PLAN = ("--plan", "vcv", "--items", "2", "--reps", "1", "--no-prompt")
#: how far a take's duration may be from its beats: both ends are mapped device beats, so
#: only the clock map's error over the take (lock bound 5 ms in these configs) separates them
DURATION_TOL_NS = 5e6


@dataclass
class BeatRun:
    returncode: int
    log: str
    out: Path
    sim_stats: dict
    forged: int = 0


def record(tmp_path: Path, *, crc: bool, drop=0.0, corrupt=0.0, forge: int = 0, seed=3):
    """One `rig record` of two 4-beat vcv takes with one camera against a virtual metronome
    (``crc``: announcing CRC16) with ``drop``/``corrupt`` rates on its lines; ``forge``
    well-framed ``BEAT n t`` lines with wrong numbers are written onto the line during the
    first take (a far number, a repeated one, one going back, in turn)."""
    link = str(tmp_path / "ttyMETRO")
    with VirtualMetronome(
        link_path=link,
        jitter_ms=(0.1, 2.0),
        drop_rate=drop,
        corrupt_rate=corrupt,
        seed=seed,
        crc=crc,
    ) as sim:
        cfg = write_config(tmp_path, port=link, cameras=1, vcv_beats=VCV_BEATS)
        out = tmp_path / "s.h5"
        rig = Rig(cfg, out, *PLAN, speed=SPEED_SPM)
        forged = 0
        if forge:
            rig.wait_line(r"event=take-begin")
            for k in range(forge):
                time.sleep(0.03)
                last = sim.truth[-1]
                now_us = sim.device_us_unwrapped(time.monotonic_ns()) % 2**32
                n = (last.n + 1000, last.n, max(0, last.n - 2))[k % 3]
                sim.inject_line(f"BEAT {n} {now_us}")
                forged += 1
        code = rig.wait(timeout=120)
        stats = {
            "sent": sim.sent_lines,
            "dropped": sim.dropped_lines,
            "corrupted": sim.corrupted_lines,
        }
    return BeatRun(code, "\n".join(rig.lines), out, stats, forged)


def link_stats(s: RawSession) -> dict[str, str]:
    """The ``metronome-stats`` event's counters (the link's, at the end of the session)."""
    ev = s.events()
    (msg,) = [m for k, m in zip(ev.kind, ev.message) if k == "metronome-stats"]
    return dict(kv.split("=") for kv in msg.split())


def port_failures(s: RawSession) -> int:
    """How often the link lost the port (a loaded host's pty can report "readiness to read but
    returned no data" several times in a row; the bytes of that read are lost with it)."""
    return int(sum(k == "metronome-unplugged" for k in s.events().kind))


def items_problems(s: RawSession) -> list[str]:
    """Items without a complete take, and takes aborted for another reason than a lost
    required beat or a lost metronome (both are redone)."""
    out = [f"{i}: no complete take" for i in ("aBa", "aBe")]
    out = [
        p for p in out if p.split(":")[0] not in {t.item for t in s.takes if t.status == "complete"}
    ]
    for t in s.takes:
        if t.status == "aborted" and not (
            "lost on the serial line" in t.reason or "metronome" in t.reason
        ):
            out.append(f"{t.take_id}: aborted: {t.reason}")
    return out


def take_problems(s: RawSession) -> list[str]:
    """What is wrong with the complete takes: a duration other than the device's
    ``VCV_BEATS`` beats, no frames, no beat numbers stored, or stored gaps that disagree with
    the beat numbers in the take's window. Empty when all is right."""
    problems = []
    for t in s.takes:
        if t.status != "complete":
            continue
        if abs((t.end_ns - t.start_ns) - VCV_BEATS * PERIOD_NS) > DURATION_TOL_NS:
            problems.append(f"{t.take_id}: duration {t.duration_s:.4f} s")
        if len(s.take_frames(t.take_id, "left")) == 0:
            problems.append(f"{t.take_id}: no frames")
        b = t.beats
        if b is None or b.last_n - b.first_n != VCV_BEATS:
            problems.append(f"{t.take_id}: beat numbers {b}")
            continue
        stored = set(s.take_beats(t.take_id).index.tolist())
        expected_missing = set(range(b.first_n, b.last_n + 1)) - stored
        if expected_missing != set(b.missing):
            problems.append(f"{t.take_id}: gaps {b.missing} but beats {sorted(stored)}")
    return problems

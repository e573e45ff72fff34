"""`rig record` under faults: SIGKILL, SIGTERM, metronome unplug, serial garbage, low disk."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import threading
import time

from tests.rig.test_daemon_e2e import Rig, takes_by_id, write_config
from tests.rig_process import RIG, rig_record
from visemecap.rig.session_file import RawSession
from visemecap.simulators.metronome import VirtualMetronome

PLAN = ("--plan", "vcv", "--items", "2", "--reps", "2")


def kill_tree(rig: Rig) -> None:
    """SIGKILL the daemon, then stop what it left behind (capture workers) with SIGTERM."""
    pgid = os.getpgid(rig.proc.pid)
    os.kill(rig.proc.pid, signal.SIGKILL)
    rig.proc.wait(timeout=10)
    try:
        os.killpg(pgid, signal.SIGTERM)
    except ProcessLookupError:
        return
    end = time.monotonic() + 10
    while time.monotonic() < end:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)


def test_sigkill_mid_take_keeps_finished_takes_and_inspect_reports_incomplete(tmp_path):
    cfg = write_config(tmp_path, cameras=1, vcv_beats=8)
    out = tmp_path / "s.h5"
    rig = Rig(cfg, out, *PLAN, "--no-prompt")
    try:
        rig.wait_line(r"event=take-end .*status=complete")
        rig.wait_line(r"event=take-begin", count=2)
        time.sleep(0.3)  # well inside the 0.8 s take
    finally:
        kill_tree(rig)
    assert rig.proc.returncode == -signal.SIGKILL
    with RawSession.open(out) as s:
        takes = list(s.takes)
        assert [t.status for t in takes] == ["complete", "incomplete"]
        first = takes[0]
        assert len(s.take_beats(first.take_id)) == 9
        assert len(s.take_frames(first.take_id, "left")) >= 15  # 30 fps x 0.8 s, a few lost
    inspect = subprocess.run(
        [
            *RIG,
            "inspect",
            str(out),
            "--takes",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert inspect.returncode == 0, inspect.stderr
    assert "1 complete" in inspect.stdout and "1 incomplete" in inspect.stdout


def test_sigterm_aborts_the_take_flushes_and_exits_0(tmp_path):
    cfg = write_config(tmp_path, cameras=0, vcv_beats=20)
    out = tmp_path / "s.h5"
    rig = Rig(cfg, out, *PLAN, "--no-prompt")
    rig.wait_line(r"event=take-begin")
    time.sleep(0.3)
    rig.proc.send_signal(signal.SIGTERM)
    assert rig.wait() == 0, rig.log
    with RawSession.open(out) as s:
        (take,) = s.takes
        assert take.status == "aborted" and "SIGTERM" in take.reason
        assert 0.25 < take.duration_s < 1.5
        assert "metronome-stats" in set(s.events().kind)
        assert len(s.take_beats(take.take_id)) >= 3


def test_metronome_unplugged_mid_take_aborts_it_and_the_session_continues(tmp_path):
    link = str(tmp_path / "ttyMETRO")
    with VirtualMetronome(ppm=-80, link_path=link, boot_s=0.3, jitter_ms=(0.1, 2.0)) as sim:
        cfg = write_config(tmp_path, port=link, cameras=0, vcv_beats=6)
        out = tmp_path / "s.h5"
        rig = Rig(cfg, out, *PLAN, "--no-prompt")
        rig.wait_line(r"event=take-begin")
        time.sleep(0.2)
        sim.unplug()
        time.sleep(0.8)
        sim.replug()
        assert rig.wait(timeout=60) == 0, rig.log
    takes = takes_by_id(out)
    aborted = [t for t in takes.values() if t.status == "aborted"]
    assert len(aborted) == 1 and "metronome" in aborted[0].reason
    complete = {(t.item, t.repetition) for t in takes.values() if t.status == "complete"}
    assert complete == {("aBa", 1), ("aBe", 1), ("aBa", 2), ("aBe", 2)}
    with RawSession.open(out) as s:
        ev = s.events()
        kinds = list(ev.kind)
        assert "metronome-unplugged" in kinds and "metronome-reconnected" in kinds
        gap = [m for k, m in zip(ev.kind, ev.message) if k == "metronome-reconnected"][0]
        assert float(gap.split()[1]) >= 0.8  # "gap 1.234 s"


def test_garbage_on_the_serial_line_is_counted_and_recording_goes_on(tmp_path):
    link = str(tmp_path / "ttyMETRO")
    with VirtualMetronome(link_path=link, jitter_ms=(0.1, 2.0), corrupt_rate=0.02) as sim:
        cfg = write_config(tmp_path, port=link, cameras=0, vcv_beats=4)
        out = tmp_path / "s.h5"
        rig = Rig(cfg, out, *PLAN, "--no-prompt")
        rig.wait_line(r"event=take-begin")
        for _ in range(10):
            sim.inject_garbage(b"\xff\x00garbage*QQ\n" + b"#" * 100 + b"\nBEAT 1 2*00\n")
            time.sleep(0.1)
        assert rig.wait(timeout=60) == 0, rig.log
    takes = takes_by_id(out)
    assert sorted(t.status for t in takes.values()) == ["complete"] * 4
    with RawSession.open(out) as s:
        ev = s.events()
        (stats,) = [m for k, m in zip(ev.kind, ev.message) if k == "metronome-stats"]
    counts = dict(kv.split("=") for kv in stats.split())
    assert int(counts["not_ascii"]) >= 10 and int(counts["too_long"]) >= 10
    # the injected "BEAT 1 2*00": a bad XOR8 check, or an XOR8 line once CRC16 is on
    assert int(counts["bad_checksum"]) + int(counts["weak_checksum"]) >= 10


def _small_filesystem(tmp_path):
    """A 48 MB tmpfs mounted for the test (root), else None."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return None
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=48m", "tmpfs", str(mnt)], capture_output=True
    )
    return mnt if r.returncode == 0 else None


def test_low_disk_stops_before_the_disk_is_full_and_keeps_what_was_recorded(tmp_path):
    mnt = _small_filesystem(tmp_path)
    if mnt is not None:
        threshold_mb, fill_mb = 16, 40  # the filler takes the tmpfs from 48 to 8 MB free
    else:  # no root: a threshold just below the current free
        mnt = tmp_path / "disk"
        threshold_mb = shutil.disk_usage(mnt).free / 1e6 - 20
        fill_mb = 30
    try:
        cfg = write_config(tmp_path, cameras=0, vcv_beats=4, min_free_mb=threshold_mb)
        out = mnt / "s.h5"
        rig = Rig(cfg, out, "--plan", "vcv", "--items", "20", "--reps", "1", "--no-prompt")
        rig.wait_line(r"event=take-end .*status=complete")
        stop = threading.Event()

        def fill():  # something else fills the disk, 4 MB at a time
            with open(mnt / "filler", "wb") as f:
                for _ in range(fill_mb // 4):
                    if stop.is_set():
                        return
                    f.write(b"\0" * 4_000_000)
                    f.flush()
                    time.sleep(0.1)

        t = threading.Thread(target=fill)
        t.start()
        code = rig.wait(timeout=60)
        stop.set()
        t.join()
        assert code == 1, rig.log
        assert "disk low" in rig.log and "min_free_mb" in rig.log
        assert shutil.disk_usage(mnt).free > 1e6  # never filled up
        with RawSession.open(out) as s:
            takes = list(s.takes)
        assert takes[0].status == "complete"
        assert all(t.status == "complete" for t in takes[:-1])
        assert takes[-1].status == "complete" or "disk low" in takes[-1].reason
        assert len(takes) < 20
    finally:
        if mnt.is_mount():
            subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_bad_config_names_file_and_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[metronome]\nport = "sim"\nsync_interval_s = "fast"\n')
    r = subprocess.run(
        rig_record(bad, tmp_path / "x.h5"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 3
    assert str(bad) in r.stderr and "metronome.sync_interval_s" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "x.h5").exists()


def test_camera_stalling_mid_take_aborts_it_and_the_session_goes_on_when_it_is_back(tmp_path):
    # one 5 s take; the camera delivers nothing from 4 s to 5.5 s after opening (reported as a
    # stall after 1 s without frames), i.e. inside the first take, which starts 1-4 s in
    cfg = write_config(tmp_path, cameras=1, vcv_beats=50)
    cfg.write_text(
        cfg.read_text().replace("camera=left&fps=30", "camera=left&stall_at=4&stall_s=1.5&fps=30")
    )
    out = tmp_path / "s.h5"
    rig = Rig(cfg, out, "--plan", "vcv", "--items", "1", "--reps", "1", "--no-prompt")
    assert rig.wait(timeout=120) == 0, rig.log
    with RawSession.open(out) as s:
        takes = list(s.takes)
        kinds = set(s.events().kind)
    assert [t.status for t in takes] == ["aborted", "complete"]
    assert "camera left" in takes[0].reason and "stall" in takes[0].reason
    assert (takes[1].item, takes[1].repetition) == (takes[0].item, takes[0].repetition)
    assert "camera-stall" in kinds

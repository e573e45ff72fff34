"""`rig record` end to end with virtual devices only: redo, quit, resume, finish."""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np

from tests.rig_process import rig_record, spawn_collected
from visemecap.rig.session_file import RawSession

CAMERA = """
[[cameras]]
name = "{0}"
uri = "sim:speaker?camera={0}&fps=30&prerender=4&seed=1"
"""


def write_config(
    tmp_path: Path,
    port: str = "sim",
    cameras: int = 2,
    vcv_beats: int = 2,
    min_free_mb: float = 1.0,
) -> Path:
    """A fast test rig: 600 spm friendly take lengths, virtual metronome unless ``port``,
    ``cameras`` virtual cameras (left, right)."""
    cams = "".join(CAMERA.format(n) for n in ("left", "right")[:cameras])
    text = f"""
[rig]
name = "test"
simulated = true
[metronome]
port = "{port}"
sync_interval_s = 0.1
lock_timeout_s = 15
lock_bound_ms = 5.0  # these tests are about takes, not the clock: lock within a second or two
[metronome.sim]
ppm = 150.0
jitter_ms = [0.1, 2.0]
start_us = 4294900000
{cams}
[takes]
count_in_beats = 1
vcv_beats = {vcv_beats}
[recording]
min_free_mb = {min_free_mb}
status_interval_s = 0.5
flush_interval_s = 0.5
allow_no_cameras = {"true" if cameras == 0 else "false"}
"""
    p = tmp_path / "rig.toml"
    p.write_text(text)
    return p


class Rig:
    """`rig record` in a subprocess (own session), its stderr collected line by line."""

    def __init__(
        self, config: Path, out: Path, *args: str, stdin: str | None = None, speed: int = 600
    ):
        cmd = rig_record(config, out, "--speed", str(speed), "--speaker", "test", *args)
        self.proc, self.stdout, self.lines = spawn_collected(cmd)
        if stdin is not None:
            self.proc.stdin.write(stdin)
        self.proc.stdin.close()

    def wait_line(self, pattern: str, count: int = 1, timeout: float = 90.0) -> list[str]:
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            got = [ln for ln in list(self.lines) if rx.search(ln)]
            if len(got) >= count:
                return got
            if self.proc.poll() is not None:
                time.sleep(0.2)
                got = [ln for ln in list(self.lines) if rx.search(ln)]
                if len(got) >= count:
                    return got
                break
            time.sleep(0.02)
        raise AssertionError(
            f"no {count}x {pattern!r} in the rig's log:\n" + "\n".join(self.lines[-40:])
        )

    def wait(self, timeout: float = 120.0) -> int:
        code = self.proc.wait(timeout=timeout)
        time.sleep(0.1)  # let the pumps finish
        return code

    @property
    def log(self) -> str:
        return "\n".join(self.lines)


def takes_by_id(path: Path) -> dict:
    with RawSession.open(path) as s:
        return {t.take_id: t for t in s.takes}


def test_record_redo_quit_resume_finish(tmp_path):
    cfg = write_config(tmp_path)
    out = tmp_path / "session.h5"
    # first run: take 1, redo it, quit
    rig = Rig(cfg, out, "--plan", "vcv", "--items", "2", "--reps", "1", stdin="r\nq\n")
    assert rig.wait() == 0, rig.log
    assert "quit: resume this session" in "\n".join(rig.stdout)
    first = takes_by_id(out)
    assert sorted(first) == ["vcv-aBa-r01-a1", "vcv-aBa-r01-a2"]
    assert first["vcv-aBa-r01-a1"].status == "superseded"
    assert first["vcv-aBa-r01-a2"].status == "complete"
    assert first["vcv-aBa-r01-a2"].supersedes == "vcv-aBa-r01-a1"
    # second run resumes: only the missing item is recorded
    rig = Rig(cfg, out, "--plan", "vcv", "--items", "2", "--reps", "1", stdin="\n")
    assert rig.wait() == 0, rig.log
    assert "plan finished" in "\n".join(rig.stdout)
    status = [ln for ln in rig.lines if ln.startswith("status ")]
    assert status and "metronome: LOCKED" in status[-1] and "plan 2/2" in status[-1]
    assert "camera left:" in status[-1] and "camera right:" in status[-1]
    with RawSession.open(out) as s:
        takes = {t.take_id: t for t in s.takes}
        assert sorted(takes) == ["vcv-aBa-r01-a1", "vcv-aBa-r01-a2", "vcv-aBe-r01-a1"]
        assert [takes[k].status for k in sorted(takes)] == ["superseded", "complete", "complete"]
        assert {t.segment for t in takes.values()} == {0, 1}
        new = takes["vcv-aBe-r01-a1"]
        assert (new.prompt, new.item, new.repetition, new.speed_spm, new.kind) == (
            "taBet",
            "aBe",
            1,
            600.0,
            "vcv",
        )
        assert new.sequence == ("D", "a", "B", "e", "D")
        for t in takes.values():
            # a take runs from a beat to a beat: vcv_beats=2 at 600 spm -> 3 beats, 0.2 s
            beats = s.take_beats(t.take_id)
            assert len(beats) == 3
            assert abs(t.duration_s - 0.2) < 0.002
            for cam in ("left", "right"):
                frames = s.take_frames(t.take_id, cam)
                assert 3 <= len(frames) <= 9  # 30 fps over 0.2 s
                assert np.isfinite(frames.markers2d).any()
        assert s.sync_samples().host_send_ns.size > 20
        kinds = set(s.events().kind)
        assert {"metronome-connected", "camera-ready", "resumed"} <= kinds


def test_no_prompt_runs_the_plan_on_the_beats_and_duration_stops_it(tmp_path):
    cfg = write_config(tmp_path, cameras=0, vcv_beats=5)
    out = tmp_path / "s.h5"
    rig = Rig(
        cfg,
        out,
        "--plan",
        "vcv",
        "--items",
        "20",
        "--reps",
        "1",
        "--no-prompt",
        "--duration",
        "2.5",
    )
    assert rig.wait() == 0, rig.log
    takes = takes_by_id(out)
    statuses = [t.status for t in takes.values()]
    assert 1 <= statuses.count("complete") < 20  # stopped before the plan's end
    assert all(s in ("complete", "aborted") for s in statuses)
    if "aborted" in statuses:
        assert "duration" in [t for t in takes.values() if t.status == "aborted"][0].reason
    assert "event=session-stopped" in rig.log and "duration" in rig.log

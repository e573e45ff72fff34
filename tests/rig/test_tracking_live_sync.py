"""The daemon's live LED sync check: per take, stored in the session, shown, flagged.

The prompted virtual cameras flash their LED on the virtual metronome's beats and stamp their
frames 1.5 ms after mid-exposure (``latency_ms`` default): the latency the daemon stores for
the session must be that within 0.05 frame plus the beat clock's stored bound (the beats the
onsets are measured against are known to that), each take's own within 0.3 frame (a take has ~5
beats; frames lost at a flash on a busy machine drop that onset or flag the take). Measured
session errors: +0.002, +0.022, -0.003 frame in three runs.

That needs exposures that fill the frame: an LED onset falling between two exposures is only
known to lie in the unexposed gap (with 3 ms exposures at 60 fps, anywhere in 13.7 ms), so the
cameras expose 16 of their 16.7 ms (shorter than the 30 ms flash). It also needs beat host
times better than 0.8 ms: the virtual metronome's serial latency is kept to 0.1-0.3 ms (with
the default 0.1-5 ms the clock fit itself carries ~1-2 ms, which the LED check would
faithfully report). A camera whose LED rectangle (from its layout) looks at a dark corner
sees no onsets: its takes are flagged ``sync-missing``.
"""

from __future__ import annotations

import re
import subprocess

import numpy as np

from tests.rig_process import rig_record
from visemecap.rig.cli import main as rig_main
from visemecap.rig.session_file import RawSession

FPS = 60.0
EXPOSURE_MS = 16.0  # of a 16.7 ms frame: an onset is never hidden for more than 0.7 ms
LATENCY_NS = 1.5e6


def test_live_sync_latency_per_take_matches_the_simulated_one(tmp_path, capsys):
    uri = f"sim:prompted?fps={FPS:g}&seed=0&exposure_ms={EXPOSURE_MS:g}&camera="
    # the right camera's layout puts the LED where there is none
    lay_cfg = tmp_path / "lay.toml"
    right = "sim:prompted?fps=30&seed=0&camera=right"  # cheaper: it only has to be flagged
    lay_cfg.write_text(f'[[cameras]]\nname = "right"\nuri = "{right}"\n')
    args = [
        "layout",
        "--config",
        str(lay_cfg),
        "--led",
        "440,10,12,12",
        "--seconds",
        "0.5",
        "--out",
        str(tmp_path / "lay"),
    ]
    assert rig_main(args) == 0
    cfg = tmp_path / "rig.toml"
    text = (
        "[metronome]\nport = \"sim\"\nsync_interval_s = 0.1\n"
        "[metronome.sim]\njitter_ms = [0.1, 0.3]\n[takes]\ncount_in_beats = 1\n"
        "vcv_beats = 4\n[recording]\nmin_free_mb = 1\n"
        f'[[cameras]]\nname = "left"\nuri = "{uri}left"\n'
        f'[[cameras]]\nname = "right"\nuri = "{right}"\n'
        f'layout = "{tmp_path}/lay/right.layout.toml"\n'
    )
    cfg.write_text(text)
    session = tmp_path / "s.h5"
    run = subprocess.run(
        rig_record(cfg, session, "--speed", "250", "--items", "3", "--reps", "1", "--no-prompt"),
        capture_output=True,
        text=True,
        timeout=150,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    with RawSession.open(session) as s:
        takes = [t for t in s.takes if t.status == "complete"]
        assert len(takes) == 3
        checks = s.sync_checks("left")
        ev = s.events()
        flagged = [m for k, m in zip(ev.kind, ev.message) if k == "sync-missing"]
        by_cam = {c: [m for m in flagged if m.split(": ")[1] == c] for c in ("left", "right")}
        # a check per take (or the take flagged: frames lost at its flashes on a busy
        # machine), then the session's over all their onsets, stored last: the one the
        # toolkit uses
        n_take_checks = len(checks["latency_ns"]) - 1
        assert n_take_checks >= 2 and n_take_checks + len(by_cam["left"]) == len(takes)
        err_frames = (np.asarray(checks["latency_ns"]) - LATENCY_NS) * FPS / 1e9
        # the onsets are measured against the mapped beats, which the daemon knows to within
        # each take's stored clock bound (a busy machine widens it): the check's own 0.05
        # frame on top of that
        bound_frames = max(t.clock_bound_ns or 0.0 for t in takes) * FPS / 1e9
        assert abs(err_frames[-1]) <= 0.05 + bound_frames, (err_frames, bound_frames)
        assert s.cameras["left"].latency_ns == checks["latency_ns"][-1]
        # a take has ~5 beats: a single take's latency within 0.3 frame
        assert np.abs(err_frames[:-1]).max() <= 0.3, err_frames
        # the camera whose LED rectangle sees no LED: every take flagged, nothing stored
        assert len(s.sync_checks("right")["latency_ns"]) == 0
        assert len(by_cam["right"]) == len(takes)
        assert {m.split(":")[0] for m in by_cam["right"]} == {t.take_id for t in takes}
    capsys.readouterr()
    assert rig_main(["inspect", str(session)]) == 0
    out = capsys.readouterr().out
    shown = re.search(r"camera left .*LED latency (-?\d+\.\d+) ms", out)
    assert shown and abs(float(shown.group(1)) - checks["latency_ns"][-1] / 1e6) < 0.006, out
    assert f"sync-missing x{len(flagged)}" in out

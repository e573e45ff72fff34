"""Recording against a metronome device model: the rig config, the run, the checks (shared by
the device-model and firmware tests, which live in two files so that the test runner can run
them side by side)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np

from tests.rig_process import rig_record
from visemecap.rig.session_file import RawSession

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

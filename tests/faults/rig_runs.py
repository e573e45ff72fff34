"""Running `rig record` with virtual devices under injected faults, and reading what it left."""

from __future__ import annotations

import re
import resource
import subprocess
from dataclasses import dataclass
from pathlib import Path

from tests.rig_process import RIG, SIM_METRONOME_TOML

CONFIG = (
    """
[rig]
name = "faults"
simulated = true
"""
    + SIM_METRONOME_TOML
    + """[[cameras]]
name = "left"
uri = "sim:speaker?camera=left&fps=30&prerender=4&seed=1"
store_every = {store_every}
{ring}
[takes]
count_in_beats = 1
vcv_beats = 3
[recording]
min_free_mb = 1.0
status_interval_s = 0.5
flush_interval_s = 0.2
"""
)


def write_config(tmp_path: Path, ring_slots: int | None, store_every: int = 2) -> Path:
    """One virtual camera storing every ``store_every``-th image (so the file grows by about
    100 kB a frame), ``ring_slots`` slots between capture and tracking (None: the default)."""
    ring = "" if ring_slots is None else f"ring_slots = {ring_slots}"
    p = tmp_path / "rig.toml"
    p.write_text(CONFIG.format(store_every=store_every, ring=ring))
    return p


def file_size_limit(limit_bytes: int):
    """A ``preexec_fn`` setting RLIMIT_FSIZE: writes past ``limit_bytes`` fail with EFBIG,
    standing in for a full disk (Python ignores SIGXFSZ, so the write returns the error)."""

    def apply():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return apply


@dataclass
class Run:
    returncode: int
    stdout: str
    stderr: str

    def saved_takes(self) -> list[str]:
        """Takes the rig logged as written complete (their end row reached the file)."""
        return re.findall(r"event=take-saved take_id=(\S+) status=complete", self.stderr)

    def tracebacks(self) -> int:
        return self.stderr.count("Traceback (most recent call last)") + self.stderr.count(
            "Exception ignored"
        )


def record(config: Path, out: Path, *args: str, preexec_fn=None, env=None) -> Run:
    cmd = [
        *RIG,
        "record",
        "--config",
        str(config),
        "--out",
        str(out),
        "--speed",
        "600",
        "--speaker",
        "faults",
        "--plan",
        "vcv",
        "--no-prompt",
        "--no-console",
        *args,
    ]
    p = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        timeout=180,
        preexec_fn=preexec_fn,
        env=env,
        stdin=subprocess.DEVNULL,
    )
    return Run(p.returncode, p.stdout, p.stderr)


def rig(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*RIG, *args], capture_output=True, text=True, timeout=120)

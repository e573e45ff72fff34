"""The command line that runs ``rig`` in a fresh interpreter, for tests that need it in a
subprocess of its own (signals, stdin, a second process holding a file)."""

from __future__ import annotations

import sys
from pathlib import Path

#: ``rig`` run by this interpreter (the worktree's environment, whatever is on PATH).
RIG = [sys.executable, "-c", "import sys; from visemecap.rig.cli import main; sys.exit(main())"]


def rig_record(config: str | Path, out: str | Path, *args: str) -> list[str]:
    """``rig record --config CONFIG --out OUT ARGS...`` as a subprocess command line."""
    return [*RIG, "record", "--config", str(config), "--out", str(out), *args]

"""Third-party readers that run on Node.js (installed by .ci/run into tests/node/node_modules
from tests/node/package.json): three.js's GLTFLoader and the Khronos glTF-Validator.

Without node or those modules a test using them skips, saying so, unless the CI environment
variable is set, where it fails.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

NODE_DIR = Path(__file__).resolve().parent / "node"


def _missing() -> str | None:
    if shutil.which("node") is None:
        return "node is missing (apt-get install nodejs npm)"
    for pkg in ("three", "gltf-validator"):
        if not (NODE_DIR / "node_modules" / pkg).is_dir():
            return f"{pkg} is missing (npm ci --prefix {NODE_DIR})"
    return None


def require_node_readers() -> None:
    """Skip (fail under CI) when the Node readers cannot run here."""
    reason = _missing()
    if reason:
        if os.environ.get("CI"):
            pytest.fail(f"CI is set and {reason}")
        pytest.skip(reason)


def run_reader(script: str, path: Path) -> dict:
    """The JSON that ``node tests/node/<script> <path>`` prints."""
    require_node_readers()
    done = subprocess.run(
        ["node", str(NODE_DIR / script), str(path)],
        cwd=NODE_DIR,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)

"""The layers of docs/architecture.md, kept by a test.

visemecap (base) < calibration < rig < toolkit; the simulators sit beside the toolkit (base,
calibration and the rig's data types and session writer, never the toolkit). Three checks:

- every module of each room, imported in a fresh interpreter (one per room), brings in no room
  it may not use (the module that does is named);
- every import statement in the rooms' source, also those inside functions, follows the same
  rules, except the few lazy imports listed in ``LAZY_EXCEPTIONS`` (which must stay inside a
  function); nothing anywhere imports the bare top-level names ``rig``, ``toolkit``,
  ``calibration`` or ``simulators``;
- ``toolkit visemes`` loads neither OpenCV, h5py, SciPy nor the simulators.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("calibration", "rig", "toolkit", "simulators")
#: rooms each room may import (the base package ``visemecap`` is open to all)
ALLOWED = {
    "base": set(),
    "calibration": {"calibration"},
    "rig": {"rig", "calibration"},
    "toolkit": {"toolkit", "calibration", "rig"},
    "simulators": {"simulators", "calibration", "rig"},
}
#: lazy imports across a layer that are allowed, each inside a function: (file, imported module
#: prefix) -> why
LAZY_EXCEPTIONS = {
    ("rig/cameras/sim.py", "visemecap.simulators"): "the rig's sim: camera source",
    ("rig/daemon.py", "visemecap.simulators.metronome"): "the virtual metronome's opener",
    ("rig/audio/source.py", "visemecap.simulators.virtual_microphone"): "the virtual "
    "microphone's opener",
    ("toolkit/cli/simulate_corpus.py", "visemecap.simulators"): "the simulate-corpus command",
    ("toolkit/demo.py", "visemecap.simulators"): "the demo on virtual devices",
    ("toolkit/evaluation/recovery.py", "visemecap.simulators"): "model recovery on generators",
    ("simulators/generators.py", "visemecap.toolkit.synthesis"): "the constraint speaker is "
    "the paper's model itself",
    ("calibration/inputs.py", "visemecap.rig.session_file"): "board views stored in a session",
}
BARE = ROOMS


def _room_of(module: str) -> str | None:
    """The room of a ``visemecap...`` module name ("base" for the base package)."""
    parts = module.split(".")
    if parts[0] != "visemecap":
        return None
    if len(parts) > 1 and parts[1] in ROOMS:
        return parts[1]
    return "base" if len(parts) > 1 and parts[1] != "configs" else None


_PROBE = r"""
import importlib, json, pkgutil, sys
package = sys.argv[1]
if package == "visemecap":
    names = [f"visemecap.{m.name}" for m in pkgutil.iter_modules(
        importlib.import_module("visemecap").__path__) if not m.ispkg]
else:
    pkg = importlib.import_module(package)
    names = [package] + [m.name for m in pkgutil.walk_packages(pkg.__path__, package + ".")]
rooms = lambda: {n.split(".")[1] for n in sys.modules if n.startswith("visemecap.")}
seen, brought = rooms(), {}
for name in names:
    if name.endswith(".__main__"):
        continue
    importlib.import_module(name)
    now = rooms()
    if now - seen:
        brought[name] = sorted(now - seen)
    seen = now
bare = sorted(n for n in ("rig", "toolkit", "calibration", "simulators") if n in sys.modules)
print(json.dumps({"brought": brought, "bare": bare, "modules": len(names)}))
"""


@pytest.mark.parametrize("room", ("base",) + ROOMS)
def test_importing_a_room_brings_in_only_the_rooms_it_may_use(room):
    package = "visemecap" if room == "base" else f"visemecap.{room}"
    done = subprocess.run(
        [sys.executable, "-c", _PROBE, package], cwd=ROOT, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["modules"] > 1
    allowed = ALLOWED[room]
    forbidden = {
        module: [r for r in rooms if r in ROOMS and r not in allowed]
        for module, rooms in report["brought"].items()
    }
    assert {m: r for m, r in forbidden.items() if r} == {}
    assert report["bare"] == []


@pytest.mark.parametrize("module", ["visemecap.simulators.speaker", "visemecap.simulators.corpus"])
def test_the_speaker_and_the_corpus_simulation_need_only_the_base(module):
    code = f"import sys, {module}; print(sorted({{n.split('.')[1] for n in sys.modules "
    code += "if n.startswith('visemecap.')} & set(sys.argv[1:])))"
    done = subprocess.run(
        [sys.executable, "-c", code, *ROOMS], cwd=ROOT, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "['simulators']"


def _imports(tree: ast.AST):
    """(module imported, line, inside a function) for every import statement."""
    out = []

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            nested = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import):
                out.extend((a.name, child.lineno, in_function) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                out.extend(
                    (f"{child.module}.{a.name}", child.lineno, in_function) for a in child.names
                )
            visit(child, nested)

    visit(tree, False)
    return out


def _python_files(*folders):
    for folder in folders:
        yield from sorted(p for p in (ROOT / folder).rglob("*.py") if "firmware" not in p.parts)


def test_every_import_statement_follows_the_layers():
    problems, used = [], set()
    for path in _python_files("visemecap", *ROOMS):
        rel = path.relative_to(ROOT).as_posix()
        room = rel.split("/")[0] if rel.split("/")[0] in ROOMS else "base"
        for module, line, lazy in _imports(ast.parse(path.read_text(encoding="utf-8"))):
            target = _room_of(module)
            if target is None or target == "base" or target in ALLOWED[room]:
                continue
            exception = next(
                (k for k in LAZY_EXCEPTIONS if k[0] == rel and module.startswith(k[1])), None
            )
            if exception is not None and lazy:
                used.add(exception)
                continue
            where = "inside a function" if lazy else "at module level"
            problems.append(f"{rel}:{line}: {room} imports {module} ({where})")
    assert problems == []
    assert used == set(LAZY_EXCEPTIONS), "an exception no longer needed: remove it"


def test_nothing_imports_the_bare_room_names():
    problems = []
    for path in _python_files("visemecap", *ROOMS, "tests", "benchmarks"):
        for module, line, _ in _imports(ast.parse(path.read_text(encoding="utf-8"))):
            if module.split(".")[0] in BARE:
                problems.append(f"{path.relative_to(ROOT)}:{line}: import {module}")
    assert problems == []


def test_toolkit_visemes_loads_only_what_it_needs(tmp_path):
    """The real command line (python -m), with Python's own import log (-X importtime)."""
    done = subprocess.run(
        [
            sys.executable,
            "-X",
            "importtime",
            "-m",
            "visemecap.toolkit.cli",
            "visemes",
            "dramáticamente",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout == "D R a B a D i K a B e N D e\n"
    imported = {
        line.rsplit("|", 1)[1].strip()
        for line in done.stderr.splitlines()
        if line.startswith("import time:") and "|" in line
    }
    assert "visemecap.toolkit.extraction.spelling" in imported  # the log is read correctly
    heavy = {"cv2", "h5py", "scipy", "matplotlib", "dask"}
    assert sorted(m for m in imported if m.split(".")[0] in heavy) == []
    assert sorted(m for m in imported if m.startswith("visemecap.simulators")) == []

"""The package as a user gets it: a wheel built from the checkout, installed into a fresh virtual
environment outside it, runs the three commands a newcomer tries first.

The new environment gets the wheel alone (``--no-deps``); the third-party packages come from
this environment's site-packages through a ``.pth`` file. A path listed in a ``.pth`` file is
only put on ``sys.path`` (the ``.pth`` files inside it are not run), so the editable install of
this checkout is not active there; the commands run with the working directory in ``tmp_path``
so the checkout's folders are not importable either, and the test asserts that every module
came from the new environment.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: what a wheel is not built from
NOT_SOURCE = (
    ".venv", ".git", "build", "*.egg-info", "__pycache__", "demo-output", ".hypothesis",
    ".pytest_cache", "tests", "benchmarks",
)  # fmt: skip

pytestmark = pytest.mark.slow


def _run(args, cwd, env, timeout=300):
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{args}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"
    return done.stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(bin folder of the new environment, its site-packages, environment variables, run dir)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(*NOT_SOURCE))
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    _run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", str(src), "-w", str(tmp)],
        tmp,
        env,
    )
    (wheel,) = tmp.glob("visemecap-*.whl")

    target = tmp / "venv"
    venv.create(target, with_pip=False)
    py = target / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
          "--no-index", str(wheel)], tmp, env)  # fmt: skip
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                     tmp, env).strip())  # fmt: skip
    # this environment's third-party packages, without running its .pth files (the editable
    # finder of the checkout is one of them)
    ours = [p for p in sys.path if p.endswith("site-packages") and Path(p).is_dir()]
    (site / "_visemecap_test_deps.pth").write_text("\n".join(ours) + "\n")
    run_dir = tmp / "run"
    run_dir.mkdir()
    return target / "bin", site, env, run_dir


def test_modules_come_from_the_new_environment(installed):
    bin_dir, site, env, run_dir = installed
    probe = (
        "import json, sys; import visemecap, visemecap.corpus, visemecap.paths, "
        "visemecap.toolkit.cli, visemecap.rig.cli, visemecap.simulators.corpus; "
        "print(json.dumps({'files': [m.__file__ for m in (visemecap, visemecap.corpus, "
        "visemecap.toolkit.cli, visemecap.rig.cli, visemecap.simulators.corpus)], "
        "'configs': str(visemecap.paths.CONFIGS), "
        "'finders': [repr(f) for f in sys.meta_path]}))"
    )
    seen = json.loads(_run([str(bin_dir / "python"), "-c", probe], run_dir, env))
    for path in seen["files"] + [seen["configs"]]:
        assert Path(path).is_relative_to(site), path
    assert (Path(seen["configs"]) / "boards").is_dir()
    assert not any("editable" in f.lower() for f in seen["finders"]), seen["finders"]


def test_toolkit_visemes(installed):
    bin_dir, _, env, run_dir = installed
    out = _run([str(bin_dir / "toolkit"), "visemes", "dramáticamente"], run_dir, env)
    assert out == "D R a B a D i K a B e N D e\n"


def test_toolkit_simulate_corpus(installed):
    bin_dir, site, env, run_dir = installed
    out_dir = run_dir / "corpus"
    args = ["simulate-corpus", "--reps", "1", "--items", "2", "--plan", "vcv", "--out"]
    out = _run([str(bin_dir / "toolkit"), *args, str(out_dir)], run_dir, env)
    assert "simulated 2 takes (female, 100 spm, task-dynamics speaker)" in out
    raw, analysis = out_dir / "female-100spm.h5", out_dir / "female-100spm.analysis.h5"
    assert raw.is_file() and analysis.is_file()
    summary = _run([str(bin_dir / "toolkit"), "inspect", str(analysis)], run_dir, env)
    assert "takes       2: 2 vcv" in summary and "SIMULATED" in summary


def test_rig_record_sim_prompted(installed):
    bin_dir, _, env, run_dir = installed
    session = run_dir / "s.h5"
    args = ["record", "--config", "sim-prompted", "--duration", "5", "--no-prompt"]
    _run([str(bin_dir / "rig"), *args, "--items", "1", "--out", str(session)], run_dir, env)
    assert session.is_file()
    probe = (
        "import sys; from visemecap.rig.session_file import RawSession; "
        "s = RawSession.open(sys.argv[1]); "
        "print(s.metadata.simulated, len(s.beats().host_ns), sorted(s.cameras))"
    )
    out = _run([str(bin_dir / "python"), "-c", probe, str(session)], run_dir, env)
    simulated, n_beats, cameras = out.split(" ", 2)
    # the duration is wall-clock time on a shared machine: how many takes fit varies, but the
    # metronome beats from the first second and both cameras are in the file
    assert simulated == "True" and int(n_beats) >= 1
    assert cameras.strip() == "['left', 'right']"

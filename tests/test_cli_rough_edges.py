"""The command line as a new user meets it: usage errors exit 2, `-` is standard output,
progress bars only on a terminal (and never with --quiet), an error starts on its own line,
summaries as JSON, take ids without their attempt, output folders that cannot be, and no
Python class names in messages."""

from __future__ import annotations

import fcntl
import json
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
from pathlib import Path

import numpy as np
import pytest

from tests.faults.metadata_fuzz import write_camera_session, write_simulated_pair
from visemecap.rig.cli import main as rig
from visemecap.toolkit.cli import main as toolkit

TARGETS = "time_s,centre,min,max\n0.0,0,-0.1,0.1\n0.2,1.5,1.2,1.8\n0.4,0,-0.1,0.1\n"
TOOLKIT = [
    sys.executable,
    "-c",
    "import sys; from visemecap.toolkit.cli import main; sys.exit(main())",
]
CLASS_NAME = re.compile(r"\b\w+Error\b|\bvisemecap\.[\w.]+\.[A-Z]\w+|Traceback")


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """A simulated raw session and its auto-labelled analysis file."""
    return write_simulated_pair(tmp_path_factory.mktemp("sim"))


@pytest.fixture(scope="module")
def cameras(tmp_path_factory):
    """A raw session with two cameras and attempts a1 (complete), a2 (aborted), a3."""
    return write_camera_session(tmp_path_factory.mktemp("cam") / "cameras.h5")


@pytest.fixture
def targets(tmp_path):
    p = tmp_path / "targets.csv"
    p.write_text(TARGETS)
    return p


# -- usage errors exit 2 -------------------------------------------------------------------
@pytest.mark.parametrize(
    "argv",
    [
        ["synth", "--library", "X"],  # --library without --word
        ["synth", "--word", "aBa"],  # no source of targets
        ["synth", "--targets", "t.csv", "--fps", "0"],
        ["synth", "--targets", "t.csv", "--fps", "nan"],
        ["synth", "--targets", "t.csv", "--csv", "-", "--out", "-"],
        ["simulate-corpus", "--out", "x", "--noise", "-1"],
        ["simulate-corpus", "--out", "x", "--noise", "nan"],
        ["simulate-corpus", "--out", "x", "--reps", "0"],
    ],
)
def test_usage_errors_exit_2_before_any_work(argv, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert toolkit(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("toolkit: error: ") and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_export_pcs_as_c3d_is_a_usage_error(sim, capsys):
    _, analysis = sim
    assert toolkit(["export", str(analysis), "--what", "pcs", "--format", "c3d"]) == 2
    assert "--format c3d exports --what markers" in capsys.readouterr().err


def test_rig_check_seconds_out_of_range_exits_2(capsys):
    assert rig(["check", "--config", "sim", "--seconds", "-1"]) == 2
    assert "--seconds -1: expected 0.5 to 3600 seconds" in capsys.readouterr().err


def test_a_plot_that_is_not_png_is_refused(targets, tmp_path, capsys):
    assert toolkit(["synth", "--targets", str(targets), "--plot", str(tmp_path / "x.csv")]) == 2
    assert "name it *.png" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


# -- '-' is standard output ------------------------------------------------------------------
def _stdout_of(argv: list[str]) -> bytes:
    done = subprocess.run([*TOOLKIT, *argv], capture_output=True, timeout=300)
    assert done.returncode == 0, done.stderr.decode()
    return done.stdout


def test_dash_writes_synth_outputs_to_stdout(targets, tmp_path):
    csv = _stdout_of(["synth", "--targets", str(targets), "--csv", "-"]).decode()
    assert csv.splitlines()[0] == "time_s,value,velocity,acceleration"
    assert len(csv.splitlines()) == 1 + 121  # 0.4 s at 300 fps, both ends
    doc = json.loads(_stdout_of(["synth", "--targets", str(targets), "--out", "-"]))
    assert doc["format"] == "visemecap.curve"
    png = _stdout_of(["synth", "--targets", str(targets), "--plot", "-"])
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    assert not list(tmp_path.glob("-*")) and not Path("-").exists()


def test_dash_for_board_and_calibration_report(tmp_path):
    from visemecap.calibration.model import save_camera_model
    from visemecap.simulators.boards import default_rig

    svg = _stdout_of(["board", "render", "aprilgrid_6x5_30mm", "--out", "-"])
    assert svg.startswith(b"<svg")
    pdf = _stdout_of(["board", "render", "aprilgrid_6x5_30mm", "--out", "-", "--format", "pdf"])
    assert pdf.startswith(b"%PDF")
    model = save_camera_model(default_rig(baseline_mm=120.0), tmp_path / "cal.toml")
    png = _stdout_of(["calibration", "report", str(model), "--png", "-"])
    assert png.startswith(b"\x89PNG")
    assert not (tmp_path / "cal.coverage.png").exists()


def test_dash_for_exports(sim, cameras, capsys):
    raw, analysis = sim
    assert rig(["export", str(cameras), "--what", "beats", "--out", "-"]) == 0
    assert capsys.readouterr().out.splitlines()[0] == "index,device_us,host_ns"
    assert toolkit(["export", str(analysis), "--what", "pcs", "--out", "-"]) == 0
    assert capsys.readouterr().out.startswith("take_id,time_s,pc1")
    assert not Path("-").exists()


# -- output folders, and take ids as file names ----------------------------------------------
def test_textgrid_folder_inside_a_file_is_refused(sim, tmp_path, capsys):
    _, analysis = sim
    readme = tmp_path / "README.md"
    readme.write_text("not a folder")
    code = toolkit(["labels", "export", str(analysis), "--textgrid", str(readme / "tg")])
    assert code == 3
    err = capsys.readouterr().err
    assert f"is inside {readme}, which is a file" in err and not CLASS_NAME.search(err)


def test_board_into_a_missing_folder_and_existing_file(tmp_path, capsys):
    assert (
        toolkit(["board", "render", "aprilgrid_6x5_30mm", "--out", str(tmp_path / "no/b.svg")]) == 3
    )
    assert "no such folder" in capsys.readouterr().err
    out = tmp_path / "b.svg"
    out.write_text("precious")
    assert toolkit(["board", "render", "aprilgrid_6x5_30mm", "--out", str(out)]) == 3
    assert out.read_text() == "precious"
    assert toolkit(["board", "render", "aprilgrid_6x5_30mm", "--out", str(out), "--force"]) == 0
    assert out.read_text().startswith("<svg")


def test_simulate_corpus_onto_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    assert toolkit(["simulate-corpus", "--out", str(f), "--items", "1", "--reps", "1"]) == 3
    assert "is a file; expected a folder" in capsys.readouterr().err


def test_a_crafted_take_id_cannot_name_a_file_outside_the_folder(sim, tmp_path, capsys):
    from tests.faults.metadata_fuzz import write_crafted_take_id

    _, analysis = sim
    crafted = write_crafted_take_id(analysis, tmp_path / "crafted.analysis.h5")
    out = tmp_path / "deep" / "tg"
    assert toolkit(["labels", "export", str(crafted), "--textgrid", str(out)]) == 3
    assert "cannot be a file name" in capsys.readouterr().err
    assert not (tmp_path / "x.TextGrid").exists()


# -- take ids without their attempt ----------------------------------------------------------
def test_take_id_without_attempt_means_the_latest_complete_attempt(cameras, tmp_path, capsys):
    from visemecap.rig.session_file import RawSession

    with RawSession.open(cameras) as s:
        assert s.take("vcv-aNa-r01").take_id == "vcv-aNa-r01-a1"  # a2 aborted, a3 incomplete
        assert s.take("vcv-aNa-r01-a3").take_id == "vcv-aNa-r01-a3"
    out = tmp_path / "v.mkv"
    assert rig(["view", str(cameras), "--take", "vcv-aNa-r01", "--out", str(out)]) == 0
    assert "take vcv-aNa-r01-a1" in capsys.readouterr().out and out.stat().st_size > 0
    assert rig(["view", str(cameras), "--take", "vcv-aNa-r1", "--out", str(out), "--force"]) == 3
    assert "did you mean vcv-aNa-r01-a" in capsys.readouterr().err


def test_view_of_a_session_without_cameras(sim, tmp_path, capsys):
    raw, _ = sim
    assert rig(["view", str(raw), "--take", "vcv-aBa-r01", "--out", str(tmp_path / "v.mp4")]) == 3
    assert "has no cameras" in capsys.readouterr().err


# -- JSON summaries ------------------------------------------------------------------------
def test_inspect_json_matches_the_text(cameras, capsys):
    assert rig(["inspect", str(cameras), "--json", "--takes"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["takes"] == {"complete": 1, "aborted": 1, "superseded": 0, "incomplete": 1}
    assert [c["name"] for c in doc["cameras"]] == ["left", "right"]
    assert doc["cameras"][0]["frames"] == 100 and doc["cameras"][0]["dropped_frames"] == 2
    assert doc["cameras"][0]["led_latency_ms"] == pytest.approx(1.5)
    assert doc["beats"] == 3 and doc["beat_interval_s"] == pytest.approx(0.3)
    assert [t["take_id"] for t in doc["take_list"]][0] == "vcv-aNa-r01-a1"
    assert rig(["inspect", str(cameras)]) == 0
    text = capsys.readouterr().out
    # the camera's name and URI stay apart, whatever the name's length
    assert "\n  camera right  sim:right  64x48 @ 300 fps" in text
    assert "3 markers: 100 frames" in text


def test_toolkit_inspect_json(sim, capsys):
    raw, analysis = sim
    assert toolkit(["inspect", str(analysis), "--json", "--takes"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["format"] == "visemecap.analysis" and doc["takes"] == len(doc["take_list"])
    assert doc["labels"]["truth"] == doc["takes"] and doc["labels"]["auto"] > 0
    assert toolkit(["inspect", str(raw), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["format"] == "visemecap.raw"


def test_devices_json(capsys):
    assert rig(["devices", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == {"video", "serial"}
    assert all(v["uri"].startswith("v4l2:/dev/video") for v in doc["video"])


def test_calibration_report_json(tmp_path, capsys):
    from visemecap.calibration.model import save_camera_model
    from visemecap.simulators.boards import default_rig

    model = save_camera_model(default_rig(baseline_mm=120.0), tmp_path / "cal.toml")
    assert toolkit(["calibration", "report", str(model), "--json", "--no-png"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["pair"]["baseline_mm"] == pytest.approx(120.0, abs=0.1)
    assert np.asarray(doc["cameras"][0]["matrix_px"]).shape == (3, 3)
    assert not (tmp_path / "cal.coverage.png").exists()
    assert toolkit(["calibration", "report", str(model), "--png", str(tmp_path / "x.h5")]) == 2


# -- progress bars: terminals only, --quiet, errors on a fresh line -------------------------
def _terminal() -> tuple[int, int]:
    """A pseudo-terminal (master, slave) of 24 x 80 characters (a fresh one has 0 x 0, on
    which tqdm draws nothing)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    return master, slave


def _read_all(master: int) -> str:
    chunks = []
    while select.select([master], [], [], 1.0)[0]:
        try:
            data = os.read(master, 65536)
        except OSError:  # the writer closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    return b"".join(chunks).decode("utf-8", "replace")


def _run_on_terminal(argv: list[str], cwd: Path) -> str:
    """``toolkit ARGV`` with stderr on a pseudo-terminal; what it wrote there."""
    master, slave = _terminal()
    proc = subprocess.Popen(
        [*TOOLKIT, *argv],
        stdout=subprocess.DEVNULL,
        stderr=slave,
        cwd=cwd,
        stdin=subprocess.DEVNULL,
    )
    os.close(slave)
    chunks = []
    while proc.poll() is None:
        chunks.append(_read_all(master))
    chunks.append(_read_all(master))
    os.close(master)
    return "".join(chunks)


SIMULATE = ["simulate-corpus", "--out", "s", "--items", "1", "--reps", "1", "--plan", "vcv"]


def test_progress_bar_only_on_a_terminal_and_never_with_quiet(tmp_path):
    piped = subprocess.run([*TOOLKIT, *SIMULATE], capture_output=True, text=True, cwd=tmp_path)
    assert piped.returncode == 0 and "\r" not in piped.stderr and "simulating" not in piped.stderr
    on_terminal = _run_on_terminal([*SIMULATE[:2], "t", *SIMULATE[3:]], tmp_path)
    assert "simulating" in on_terminal and "\r" in on_terminal
    quiet = _run_on_terminal([*SIMULATE[:2], "q", *SIMULATE[3:], "--quiet"], tmp_path)
    assert "simulating" not in quiet and "\r" not in quiet.replace("\r\n", "\n")


def test_an_error_on_a_terminal_starts_on_its_own_line(tmp_path, monkeypatch):
    """A command that fails while its bar is drawn: the bar is cleared before the message."""
    from visemecap.errors import InputError
    from visemecap.progress import progress

    master, slave = _terminal()
    term = os.fdopen(slave, "w", buffering=1)
    monkeypatch.setattr(sys, "stderr", term)

    def failing(args):
        bar = progress(total=10, desc="working")
        bar.update(4)
        bar.refresh()
        raise InputError("something was wrong")

    import visemecap.toolkit.cli.visemes as visemes

    monkeypatch.setattr(visemes, "run", failing)
    assert toolkit(["visemes", "hola"]) == 3
    term.flush()
    text = _read_all(master)
    term.close()
    os.close(master)
    assert "working" in text
    before, _, _ = text.partition("toolkit: error: something was wrong")
    line = re.split(r"[\r\n]", before)[-1]  # what is on the message's line before it
    assert line.strip() == "", repr(before[-120:])


# -- messages name no Python classes ----------------------------------------------------------
def test_the_wrong_kind_of_file_is_named_in_words(sim, capsys):
    raw, analysis = sim
    assert toolkit(["export", str(raw), "--what", "pcs"]) == 3
    err = capsys.readouterr().err
    assert "this is a raw session file, expected an analysis file" in err
    assert not CLASS_NAME.search(err)
    assert rig(["export", str(analysis), "--what", "beats"]) == 3
    err = capsys.readouterr().err
    assert "toolkit export" in err and not CLASS_NAME.search(err)

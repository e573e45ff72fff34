"""`rig inspect`, `rig export` and `toolkit export` on files with known contents."""

import csv
import io
import os
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest

from tests.rig_process import RIG
from visemecap.rig.cli import main as rig_main
from visemecap.rig.session_file import RawSessionWriter, SessionMetadata, TakeStart
from visemecap.toolkit.analysis_file import (
    AnalysisFile,
    AnalysisMetadata,
    Labels,
    TakeCurves,
    TruthCurves,
)
from visemecap.toolkit.cli import main as toolkit_main

PERIOD_NS = 3_333_333
MARKERS = ["lip,upper", "chin", "jaw_l"]  # a comma in a name: the CSV must quote it


def _take(tid, start, supersedes=None):
    return TakeStart(
        tid, "taNat", "aNa", 2, 100.0, "vcv", ("D", "a", "N", "a", "D"), start, supersedes
    )


def _raw(path):
    """Two cameras at 300 fps for 600 frames; T1 complete (frames 0-99), T2 aborted then
    superseded by T3 (frames 200-299), T4 incomplete (from frame 500)."""
    with RawSessionWriter.create(path, SessionMetadata("S9", "male", 200.0, "", "1", False)) as w:
        for cam in ("cam0", "cam1"):
            w.add_camera(cam, f"sim:{cam}", 512, 384, 300.0, MARKERS, False)
        idx = np.arange(600)
        xy = np.stack(
            [idx[:, None] + np.arange(3) * 0.125, idx[:, None] * 0.5 + 0.0625 + np.zeros(3)],
            axis=-1,
        ).astype(np.float32)
        xy[idx % 10 == 0, 1] = np.nan  # chin not seen in every 10th frame
        for cam, off in (("cam0", 0), ("cam1", 1000)):
            w.append_frames(
                cam,
                idx,
                idx * PERIOD_NS,
                -np.ones(600),
                np.zeros(600, np.uint32),
                xy + off,
                np.zeros(600, np.float32),
            )
        w.add_drop("cam1", 120, 121 * PERIOD_NS, 3, "driver sequence gap")
        w.append_beats(
            [0, 1, 2],
            [4294967290, 10, 300010],
            [4294967290, 4294967306, 4295267306],
            [5, 300_000_005, 600_000_005],
        )
        w.add_event(7, "metronome-unplugged", "gap 0.2 s")
        w.begin_take(_take("T1", 0))
        w.end_take("T1", "complete", 99 * PERIOD_NS)
        w.begin_take(_take("T2", 100 * PERIOD_NS))
        w.end_take("T2", "aborted", 150 * PERIOD_NS, "camera cam1 stalled")
        w.begin_take(_take("T3", 200 * PERIOD_NS, supersedes="T2"))
        w.end_take("T3", "complete", 299 * PERIOD_NS)
        w.begin_take(_take("T4", 500 * PERIOD_NS))
    return xy


def _analysis(path):
    meta = AnalysisMetadata("s.h5", "S9", "male", 200.0, True, "visemecap-default-1", "1")
    with AnalysisFile.create(path, meta) as a:
        for k in range(3):
            t = np.arange(4) / 300.0
            a.write_take(
                TakeCurves(
                    f"T{k}",
                    "aNa",
                    "vcv",
                    k,
                    200.0,
                    ("a", "N", "a"),
                    t,
                    np.arange(28.0).reshape(4, 7) / 3 + k,
                )
            )
            a.write_labels(
                f"T{k}", Labels(["a", "N", "a"], np.array([0.1, 0.2, 0.3]) + k, "truth", np.ones(3))
            )
            a.write_truth(f"T{k}", TruthCurves(t, np.zeros((4, 7)), np.zeros((3, 7))))
        a.write_labels(
            "T0", Labels(["a", "N"], np.array([0.11, 0.21]), "auto", np.array([0.8, 0.6]))
        )
        a.write_labels("T1", Labels(["a"], np.array([1.5]), "auto", np.array([0.7])))
        a.write_labels(
            "T1", Labels(["a", "N", "a"], np.array([1.1, 1.2, 1.3]), "manual", np.ones(3))
        )
        a.write_evaluation("exp01", {"rms": np.array([0.1])})


def test_inspect_summarises_a_raw_session(tmp_path, capsys):
    path = tmp_path / "s.h5"
    _raw(path)
    assert rig_main(["inspect", str(path), "--takes"]) == 0
    out = capsys.readouterr().out
    assert "takes       4: 2 complete, 0 aborted, 1 superseded, 1 incomplete" in out
    assert "incomplete  T4" in out
    assert "durations   complete: min 0.33 s, median 0.33 s, max 0.33 s, total 0.7 s" in out
    # frames in complete takes: T1 0..99 and T3 200..299
    assert (
        "camera cam0  sim:cam0  512x384 @ 300 fps, 3 markers: 600 frames (300.0 fps measured), "
        "200 in complete takes, 0 drop record(s) (0 frames lost)" in out
    )
    assert "1 drop record(s) (3 frames lost)" in out
    assert "beats       3 (median interval 0.300 s = 200.0 per min)" in out
    assert "events      1: metronome-unplugged x1" in out
    assert "T2  aNa  2  100  vcv  superseded  0.167  0  camera cam1 stalled" in out
    # a camera name of any length stays apart from its URI
    assert "\n  camera cam1  sim:cam1  " in out


def test_inspect_summarises_an_analysis_file(tmp_path, capsys):
    path = tmp_path / "a.h5"
    _analysis(path)
    assert rig_main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "analysis file" in out and "SIMULATED" in out
    assert "takes       3: 3 vcv" in out
    assert "frames      12 (per take min 4, median 4, max 4)" in out
    assert "labels      1 takes manual, 2 takes auto, 3 takes truth" in out
    assert "truth       3 takes" in out and "evaluation  1 tables: exp01" in out


@pytest.mark.parametrize(
    "kind,message",
    [
        ("missing", "no such file"),
        ("text", "not an HDF5 file"),
        ("random", "not an HDF5 file"),
        ("random_hdf5_head", "corrupt or unreadable HDF5"),
        ("truncated", "truncated HDF5 file"),
        ("foreign", "not a visemecap file"),
        ("newer", "format_version 2 is not supported"),
    ],
)
def test_inspect_rejects_bad_files_with_exit_3(tmp_path, capsys, kind, message):
    path = tmp_path / "bad.h5"
    if kind == "text":
        path.write_text("index,device_us,host_ns\n1,2,3\n")
    elif kind == "random":
        path.write_bytes(np.random.default_rng(1).bytes(20000))
    elif kind == "random_hdf5_head":  # HDF5 signature, then garbage
        path.write_bytes(b"\x89HDF\r\n\x1a\n" + np.random.default_rng(2).bytes(20000))
    elif kind == "truncated":
        _raw(tmp_path / "good.h5")
        data = (tmp_path / "good.h5").read_bytes()
        path.write_bytes(data[: len(data) // 3])
    elif kind == "foreign":
        with h5py.File(path, "w") as f:
            f["frames"] = np.zeros(3)
    elif kind == "newer":
        _raw(path)
        with h5py.File(path, "r+") as f:
            f.attrs["format_version"] = 2
    assert rig_main(["inspect", str(path)]) == 3
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and message in err and "Traceback" not in err


def test_inspect_of_a_session_being_recorded_fails_at_once_with_a_clear_message(tmp_path):
    path = tmp_path / "live.h5"
    child = textwrap.dedent("""
        import sys
        from visemecap.rig.session_file import RawSessionWriter, SessionMetadata
        w = RawSessionWriter.create(sys.argv[1], SessionMetadata("s", "f", 100.0, "", "1", False))
        print("recording", flush=True)
        sys.stdin.readline()
        w.close()
    """)
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    writer = subprocess.Popen(
        [sys.executable, "-c", child, str(path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert writer.stdout.readline().strip() == "recording"
        t0 = time.monotonic()
        r = subprocess.run(
            [
                *RIG,
                "inspect",
                str(path),
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=60,
        )
        assert time.monotonic() - t0 < 30  # no waiting for the lock (just interpreter start-up)
        assert r.returncode == 3
        assert "open for writing by another process" in r.stderr and "live status" in r.stderr
    finally:
        writer.communicate("\n", timeout=30)
    assert rig_main(["inspect", str(path)]) == 0  # readable once the rig closed it


def _csv(text):
    return list(csv.reader(io.StringIO(text)))


def test_rig_export_writes_beats_takes_and_markers2d(tmp_path, capsys):
    path = tmp_path / "s.h5"
    xy = _raw(path)
    assert rig_main(["export", str(path), "--what", "beats", "--format", "csv"]) == 0
    assert _csv(capsys.readouterr().out) == [
        ["index", "device_us", "host_ns"],
        ["0", "4294967290", "5"],
        ["1", "10", "300000005"],
        ["2", "300010", "600000005"],
    ]
    assert rig_main(["export", str(path), "--what", "takes"]) == 0
    assert _csv(capsys.readouterr().out) == [
        ["take_id", "item", "repetition", "speed", "start_ns", "end_ns", "status"],
        ["T1", "aNa", "2", "100", "0", str(99 * PERIOD_NS), "complete"],
        ["T2", "aNa", "2", "100", str(100 * PERIOD_NS), str(150 * PERIOD_NS), "superseded"],
        ["T3", "aNa", "2", "100", str(200 * PERIOD_NS), str(299 * PERIOD_NS), "complete"],
        ["T4", "aNa", "2", "100", str(500 * PERIOD_NS), "", "incomplete"],
    ]

    out = tmp_path / "m.csv"
    assert (
        rig_main(
            [
                "export",
                str(path),
                "--what",
                "markers2d",
                "--out",
                str(out),
                "--take",
                "T3",
                "--camera",
                "cam1",
            ]
        )
        == 0
    )
    rows = _csv(out.read_text())
    assert rows[0] == ["take_id", "camera", "frame", "host_ns", "marker", "x", "y"]
    # frames 200..299, 3 markers each, chin missing in the 10 frames with index % 10 == 0
    assert len(rows) - 1 == 100 * 3 - 10
    assert rows[1] == [
        "T3",
        "cam1",
        "200",
        str(200 * PERIOD_NS),
        "lip,upper",
        f"{xy[200, 0, 0] + 1000:.4f}",
        f"{xy[200, 0, 1] + 1000:.4f}",
    ]
    assert rows[2][4] == "jaw_l"  # chin of frame 200 not seen: no row
    r = rows[4]  # frame 201, chin
    assert r[2:] == ["201", str(201 * PERIOD_NS), "chin", "1201.1250", "1100.5625"]
    assert rig_main(["export", str(path), "--what", "markers2d", "--out", str(out)]) == 3
    assert "already exists" in capsys.readouterr().err
    assert rig_main(["export", str(path), "--what", "markers2d", "--out", str(out), "--force"]) == 0
    rows = _csv(out.read_text())
    # complete T1 and T3, aborted T2 (100..150), incomplete T4 (500..599), both cameras
    frames = 100 + 51 + 100 + 100
    assert len(rows) - 1 == 2 * (3 * frames - 10 - 6 - 10 - 10)
    assert {r[0] for r in rows[1:]} == {"T1", "T2", "T3", "T4"}


def test_toolkit_export_writes_pcs_and_labels(tmp_path, capsys):
    path = tmp_path / "a.h5"
    _analysis(path)
    assert toolkit_main(["export", str(path), "--what", "pcs", "--format", "csv"]) == 0
    rows = _csv(capsys.readouterr().out)
    assert rows[0] == ["take_id", "time_s"] + [f"pc{i}" for i in range(1, 8)]
    assert len(rows) == 1 + 3 * 4
    want = np.arange(28.0).reshape(4, 7) / 3 + 2
    last = rows[-1]
    assert last[0] == "T2" and float(last[1]) == pytest.approx(3 / 300, rel=1e-9)
    np.testing.assert_allclose([float(v) for v in last[2:]], want[3], rtol=1e-8)

    assert toolkit_main(["export", str(path), "--what", "labels"]) == 0
    assert _csv(capsys.readouterr().out) == [
        ["take_id", "index", "viseme", "time_s", "source"],
        ["T0", "0", "a", "0.11", "auto"],
        ["T0", "1", "N", "0.21", "auto"],
        ["T1", "0", "a", "1.1", "manual"],
        ["T1", "1", "N", "1.2", "manual"],
        ["T1", "2", "a", "1.3", "manual"],
    ]  # T2 has only truth: not exported by default
    assert (
        toolkit_main(["export", str(path), "--what", "labels", "--source", "truth", "--take", "T2"])
        == 0
    )
    assert _csv(capsys.readouterr().out)[1:] == [
        ["T2", "0", "a", "2.1", "truth"],
        ["T2", "1", "N", "2.2", "truth"],
        ["T2", "2", "a", "2.3", "truth"],
    ]
    assert toolkit_main(["export", str(path), "--what", "labels", "--take", "T9"]) == 3
    raw = tmp_path / "s.h5"
    _raw(raw)
    assert toolkit_main(["export", str(raw), "--what", "pcs"]) == 3
    assert "raw session file" in capsys.readouterr().err

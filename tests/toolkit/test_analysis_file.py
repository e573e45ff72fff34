"""Analysis file: round trips of every record type, label preference, crash-safe updates."""

import os
import signal
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from visemecap.errors import InputError
from visemecap.rig.session_file import RawSessionWriter, SessionMetadata
from visemecap.toolkit.analysis_file import (
    AnalysisFile,
    AnalysisMetadata,
    Labels,
    TakeCurves,
    TruthCurves,
)

META = AnalysisMetadata(
    raw_session_path="female-100spm.h5",
    raw_session_id="sim-female-100",
    speaker="female",
    speed_spm=100.0,
    simulated=True,
    face_model="visemecap-default-1",
    software_version="9.9.9",
    created_utc="2026-12-13T08:00:00+00:00",
)


def _curves(k, n=None, markers=False, pose=False):
    n = n or 50 + 7 * k
    t = np.arange(n) / 300.0
    pcs = np.sin(t[:, None] * (k + 1) + np.arange(7))  # known values per take
    return TakeCurves(
        take_id=f"T{k:04d}",
        item="aNa" if k % 2 else "oCHi",
        kind="vcv",
        repetition=k % 10,
        speed_spm=100.0,
        sequence=("D", "a", "N", "a", "D"),
        times_s=t,
        pcs=pcs,
        markers3d=(np.arange(n * 4 * 3).reshape(n, 4, 3) * 0.01 + k) if markers else None,
        head_pose=np.tile(np.eye(4), (n, 1, 1)) * (1 + k) if pose else None,
        quality={"snr_db": 30.5 + k, "gaps": [1, 2]},
        start_ns=10**9 * k,
    )


def _labels(k, source, shift=0.0):
    return Labels(
        visemes=["a", "N", "a"],
        times_s=np.array([0.1, 0.2, 0.3]) + shift + k,
        source=source,
        confidence=np.array([0.9, 0.5, 1.0]),
    )


def _assert_curves_equal(got, want):
    for f in (
        "take_id",
        "item",
        "kind",
        "repetition",
        "speed_spm",
        "sequence",
        "quality",
        "start_ns",
    ):
        assert getattr(got, f) == getattr(want, f), f
    np.testing.assert_array_equal(got.times_s, want.times_s)
    np.testing.assert_array_equal(got.pcs, want.pcs)
    for f in ("markers3d", "head_pose"):
        w = getattr(want, f)
        if w is None:
            assert getattr(got, f) is None
        else:
            np.testing.assert_allclose(getattr(got, f), w, rtol=1e-6)  # markers3d is float32


def _make(path, n=6):
    with AnalysisFile.create(path, META) as a:
        for k in range(n):
            a.write_take(_curves(k, markers=k == 1, pose=k == 2))
            a.write_truth(
                f"T{k:04d}",
                TruthCurves(
                    times_s=np.arange(10) / 300,
                    pcs=np.full((10, 7), k + 0.5),
                    targets_pc=np.eye(7)[:5] * k,
                    produced_pc=np.eye(7)[:5] * k * 0.9 if k else None,
                ),
            )
            a.write_labels(f"T{k:04d}", _labels(k, "truth"))
            if k % 2 == 0:
                a.write_labels(f"T{k:04d}", _labels(k, "auto", 0.01))
        a.write_labels("T0000", _labels(0, "manual", 0.02))


def test_every_record_type_round_trips(tmp_path):
    path = tmp_path / "x.analysis.h5"
    _make(path)
    with AnalysisFile.open(path, "r+", stage="extract") as a:
        a.write_library(
            {
                "visemes": {"B": {"target_pc": np.arange(7.0), "n": np.int64(3)}},
                "mu": 1e-6,
                "types": ("static", "coarticulated"),
            }
        )
        a.write_evaluation(
            "exp01",
            {
                "word": ["JiBeKiRoNa", "x"],
                "rms": np.array([0.5, 0.25]),
                "n": np.array([3, 4]),
                "ok": np.array([True, False]),
            },
            {"mu": 1e-6, "experiment": 1},
        )
    with AnalysisFile.open(path) as a:
        assert a.metadata == META
        assert a.format_version == 1
        assert a.takes() == [f"T{k:04d}" for k in range(6)]
        for k in range(6):
            _assert_curves_equal(a.read_take(f"T{k:04d}"), _curves(k, markers=k == 1, pose=k == 2))
        bulk = list(a.iter_takes())
        assert [c.take_id for c in bulk] == a.takes()
        _assert_curves_equal(bulk[1], _curves(1, markers=True))
        tr = a.read_truth("T0003")
        np.testing.assert_array_equal(tr.pcs, np.full((10, 7), 3.5))
        np.testing.assert_array_equal(tr.targets_pc, np.eye(7)[:5] * 3)
        np.testing.assert_array_equal(tr.produced_pc, np.eye(7)[:5] * 3 * 0.9)
        assert a.read_truth("T0000").produced_pc is None
        assert a.truth_takes() == a.takes()
        assert a.read_library() == {
            "visemes": {"B": {"target_pc": list(range(7)), "n": 3}},
            "mu": 1e-6,
            "types": ["static", "coarticulated"],
        }
        assert a.evaluations() == ["exp01"]
        ev = a.read_evaluation("exp01")
        assert list(ev.columns) == ["word", "rms", "n", "ok"]
        assert list(ev.columns["word"]) == ["JiBeKiRoNa", "x"]
        np.testing.assert_array_equal(ev.columns["rms"], [0.5, 0.25])
        assert ev.columns["ok"].dtype == bool and ev.attrs == {"mu": 1e-6, "experiment": 1}
        assert [h["stage"] for h in a.history()] == ["create", "extract"]
        with pytest.raises(InputError, match="no take"):
            a.read_take("nope")
        with pytest.raises(ValueError, match="not open for writing"):
            a.write_labels("T0000", _labels(0, "auto"))
    with h5py.File(path, "r") as f:
        assert f.attrs["format"] == "visemecap.analysis" and f.attrs["format_version"] == 1
        assert f.libver[0] == "earliest"


def test_read_labels_prefers_manual_then_auto_and_never_returns_truth_unasked(tmp_path):
    path = tmp_path / "x.analysis.h5"
    _make(path)
    with AnalysisFile.open(path) as a:
        manual = a.read_labels("T0000")
        assert manual.source == "manual"
        np.testing.assert_allclose(manual.times_s, [0.12, 0.22, 0.32])
        assert manual.visemes == ["a", "N", "a"]
        np.testing.assert_array_equal(manual.confidence, [0.9, 0.5, 1.0])
        assert a.read_labels("T0002").source == "auto"
        assert a.read_labels("T0001") is None  # only truth: not returned by default
        assert a.read_labels("T0001", prefer=("truth",)).source == "truth"
        assert a.read_labels("T0000", prefer=("auto",)).source == "auto"
        assert a.label_sources("T0000") == ["auto", "manual", "truth"]
        assert [(t, lab.source) for t, lab in a.iter_labels()] == [
            ("T0000", "manual"),
            ("T0002", "auto"),
            ("T0004", "auto"),
        ]
        assert {lab.source for _t, lab in a.iter_labels(prefer=("truth",))} == {"truth"}


def test_replacing_curves_keeps_labels_and_drops_stale_markers(tmp_path):
    path = tmp_path / "x.analysis.h5"
    _make(path)
    with AnalysisFile.open(path, "r+", stage="reconstruct") as a:
        a.write_take(_curves(1, n=20))  # T0001 again, now without markers3d
        a.write_labels("T0003", _labels(3, "auto", 0.5))
    with AnalysisFile.open(path) as a:
        _assert_curves_equal(a.read_take("T0001"), _curves(1, n=20))
        assert a.takes() == [f"T{k:04d}" for k in range(6)]  # order unchanged
        assert a.read_labels("T0001", prefer=("truth",)).source == "truth"
        np.testing.assert_allclose(a.read_labels("T0003").times_s, [3.6, 3.7, 3.8])
        _assert_curves_equal(a.read_take("T0002"), _curves(2, pose=True))


def test_validation_errors_name_the_problem(tmp_path):
    path = tmp_path / "x.analysis.h5"
    with AnalysisFile.create(path, META) as a:
        with pytest.raises(ValueError, match="pcs"):
            a.write_take(
                TakeCurves("T", "aNa", "vcv", 1, 100.0, ("a",), np.arange(5.0), np.zeros((5, 6)))
            )
        with pytest.raises(InputError, match="no take"):
            a.write_labels("T", _labels(0, "auto"))
        a.write_take(_curves(0))
        with pytest.raises(ValueError, match="label source"):
            a.write_labels("T0000", _labels(0, "guess"))
        with pytest.raises(ValueError, match="2 visemes"):
            a.write_labels("T0000", Labels(["a", "b"], np.zeros(3), "auto", np.zeros(3)))
    recorded = AnalysisMetadata("r.h5", "r", "x", 100.0, False, "default", "1")
    with AnalysisFile.create(tmp_path / "rec.h5", recorded) as a:
        a.write_take(_curves(0))
        with pytest.raises(ValueError, match="simulated data only"):
            a.write_truth("T0000", TruthCurves(np.zeros(1), np.zeros((1, 7)), np.zeros((1, 7))))
        with pytest.raises(ValueError, match="simulated data only"):
            a.write_labels("T0000", _labels(0, "truth"))


def test_an_exception_in_a_stage_leaves_the_file_exactly_as_it_was(tmp_path):
    path = tmp_path / "x.analysis.h5"
    _make(path)
    before = path.read_bytes()
    with pytest.raises(RuntimeError):
        with AnalysisFile.open(path, "r+", stage="label") as a:
            a.write_labels("T0001", _labels(1, "auto"))
            raise RuntimeError("stage bug")
    assert path.read_bytes() == before
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_stage_killed_mid_update_leaves_the_earlier_results(tmp_path):
    """SIGKILL while a stage is writing its new version: the old version stays, whole."""
    path = tmp_path / "x.analysis.h5"
    _make(path, n=200)
    before = path.read_bytes()
    child = textwrap.dedent("""
        import sys, numpy as np
        from visemecap.toolkit import analysis_file as af
        real = af._Store.write
        def slow_write(self, dst, order):  # die halfway through writing the new file
            real(self, dst, order)
            if self.name == "curves":
                dst.flush(); print("writing", flush=True); sys.stdin.readline()
        af._Store.write = slow_write
        with af.AnalysisFile.open(sys.argv[1], "r+", stage="label") as a:
            for t in a.takes():
                a.write_labels(t, af.Labels(["a"], np.zeros(1), "auto", np.ones(1)))
            a.write_take(
                af.TakeCurves("T0000", "x", "vcv", 1, 100.0, ("a",), np.zeros(2), np.zeros((2, 7)))
            )
    """)
    proc = subprocess.Popen(
        [sys.executable, "-c", child, str(path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONPATH=os.getcwd()),
    )
    assert proc.stdout.readline().strip() == "writing"
    with pytest.raises(InputError, match="another toolkit process"):
        AnalysisFile.open(path, "r+")  # a second writer is refused while it runs
    with AnalysisFile.open(path) as a:  # readers are not blocked
        assert len(a.takes()) == 200
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    assert path.read_bytes() == before
    assert list(tmp_path.glob(".x.analysis.h5.*.tmp"))  # the dead writer's partial file
    with AnalysisFile.open(path, "r+", stage="label") as a:  # lock released by the kernel
        a.write_labels("T0005", _labels(5, "auto"))
    assert not list(tmp_path.glob(".x.analysis.h5.*.tmp"))  # cleaned up by the next writer
    with AnalysisFile.open(path) as a:
        _assert_curves_equal(a.read_take("T0000"), _curves(0))
        assert a.read_labels("T0001") is None and a.read_labels("T0005").source == "auto"


def test_create_never_overwrites_a_raw_session_or_an_existing_file(tmp_path):
    raw = tmp_path / "s.h5"
    RawSessionWriter.create(raw, SessionMetadata("s", "f", 100.0, "", "1", True)).close()
    before = raw.read_bytes()
    with pytest.raises(InputError, match="already exists"):
        AnalysisFile.create(raw, META)
    with pytest.raises(InputError, match="raw session"):
        AnalysisFile.create(raw, META, overwrite=True)
    with pytest.raises(InputError, match="raw session"):
        AnalysisFile.open(raw, "r+")
    assert raw.read_bytes() == before
    ana = tmp_path / "a.h5"
    _make(ana, n=2)
    with AnalysisFile.create(ana, META, overwrite=True) as a:
        a.write_take(_curves(7))
    with AnalysisFile.open(ana) as a:
        assert a.takes() == ["T0007"]


@pytest.mark.parametrize("kind", ["missing", "text", "random", "truncated", "foreign"])
def test_bad_files_give_a_clear_input_error(tmp_path, kind):
    path = tmp_path / "bad.h5"
    if kind == "text":
        path.write_text("take_id,time_s\n")
    elif kind == "random":
        path.write_bytes(np.random.default_rng(0).bytes(5000))
    elif kind == "truncated":
        _make(tmp_path / "good.h5")
        data = (tmp_path / "good.h5").read_bytes()
        path.write_bytes(data[: len(data) * 2 // 3])
    elif kind == "foreign":
        with h5py.File(path, "w") as f:
            f["x"] = 1
    expected = {
        "missing": "no such file",
        "text": "not an HDF5 file",
        "random": "not an HDF5 file",
        "truncated": "truncated",
        "foreign": "not a visemecap file",
    }[kind]
    with pytest.raises(InputError, match=expected):
        AnalysisFile.open(path)


def test_create_never_replaces_a_file_another_process_created_meanwhile(tmp_path):
    path = tmp_path / "a.h5"
    a = AnalysisFile.create(path, META)
    a.write_take(_curves(0))
    path.write_bytes(b"theirs")  # appeared between create() and the commit
    with pytest.raises(InputError, match="created by another process meanwhile") as exc:
        a.close()
    assert path.read_bytes() == b"theirs"
    kept = str(exc.value).rsplit("left in ", 1)[1]
    with AnalysisFile.open(kept) as work:  # this stage's results are not lost
        assert work.takes() == ["T0000"]


def test_an_update_through_a_symlink_updates_the_file_it_names(tmp_path):
    target = tmp_path / "data" / "x.analysis.h5"
    target.parent.mkdir()
    _make(target)
    link = tmp_path / "link.analysis.h5"
    link.symlink_to(target)
    with AnalysisFile.open(link, "r+") as a:
        # the same lock as the file itself: a second updater through its real name waits
        with pytest.raises(InputError, match="another toolkit process is updating"):
            AnalysisFile.open(target, "r+")
        a.write_labels("T0001", Labels(["a"], np.array([0.5]), "manual", np.ones(1)))
    assert link.is_symlink() and link.resolve() == target
    with AnalysisFile.open(target) as a:
        assert a.read_labels("T0001").source == "manual"


@pytest.mark.parametrize("fsync,calls", [(True, 2), (False, 0)])
def test_a_created_file_is_forced_to_the_disk_unless_told_not_to(
    tmp_path, monkeypatch, fsync, calls
):
    import visemecap.atomic

    synced = []
    monkeypatch.setattr(
        visemecap.atomic, "_fsync_path", lambda p, directory=False: synced.append(p)
    )
    with AnalysisFile.create(tmp_path / "a.h5", META, fsync=fsync) as a:
        a.write_take(_curves(1))
    assert len(synced) == calls  # the file, then its folder
    with AnalysisFile.open(tmp_path / "a.h5") as a:  # committed whole either way
        _assert_curves_equal(a.read_take("T0001"), _curves(1))

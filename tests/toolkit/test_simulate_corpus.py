"""toolkit simulate-corpus: what it writes agrees with the protocol and the simulator's truth."""

import numpy as np
import pytest

from visemecap.rig.session_file import RawSession
from visemecap.simulators.corpus import SESSION_START_NS, simulate_session
from visemecap.toolkit.analysis_file import AnalysisFile
from visemecap.toolkit.cli import main as toolkit


def _simulate_male_at_200x(out, *args: str) -> int:
    """Exit code of ``toolkit simulate-corpus --speaker male --speed 200 --out OUT ARGS...``."""
    return toolkit(
        ["simulate-corpus", "--speaker", "male", "--speed", "200", "--out", str(out), *args]
    )


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    code = _simulate_male_at_200x(out, "--reps", "2", "--items", "aNa,eBi,oCHo", "--seed", "4")
    assert code == 0
    return out


def test_session_layout_counts_and_beats(written):
    raw = RawSession.open(written / "male-200spm.h5")
    takes = raw.takes
    kinds = [t.kind for t in takes]
    assert kinds.count("static") == 14 and kinds.count("vcv") == 6 and kinds.count("word") == 10
    assert all(t.status == "complete" for t in takes)
    assert raw.metadata.simulated and raw.metadata.speaker == "male"
    beats = raw.beats()
    period_ns = 60e9 / 200
    np.testing.assert_allclose(np.diff(beats.host_ns), period_ns, atol=1)
    # the device counter wraps during the session and the unwrapped copy stays monotonic
    assert np.any(np.diff(beats.device_us.astype(np.int64)) < 0)
    assert np.all(np.diff(beats.device_us_unwrapped) > 0)
    # every take starts and ends on a beat, and takes do not overlap
    on_beat = set(beats.host_ns.tolist())
    for t in takes:
        assert t.start_ns in on_beat and t.end_ns in on_beat
    starts = np.array([t.start_ns for t in takes])
    ends = np.array([t.end_ns for t in takes])
    assert np.all(starts[1:] >= ends[:-1])
    vcv = next(t for t in takes if t.item == "eBi")
    assert vcv.prompt == "teBit" and tuple(vcv.sequence) == ("D", "e", "B", "i", "D")


def test_analysis_curves_and_truth_match_the_simulator(written):
    session = simulate_session("male", 200, seed=4, reps=2, items="aNa,eBi,oCHo")
    with AnalysisFile.open(written / "male-200spm.analysis.h5") as a:
        assert sorted(a.takes()) == sorted(t.take_id for t in session.takes)
        for take in session.takes[::5]:
            curves = a.read_take(take.take_id)
            np.testing.assert_allclose(curves.pcs, take.measured_pcs)
            truth = a.read_truth(take.take_id)
            np.testing.assert_allclose(truth.pcs, take.utterance.pcs)
            noise = curves.pcs - truth.pcs
            assert 0.02 < noise.std() < 0.04  # the documented 0.03 mm
            labels = a.read_labels(take.take_id, prefer=("truth",))
            assert labels.source == "truth" and labels.visemes == list(take.sequence)
            np.testing.assert_allclose(labels.times_s, take.utterance.instants_s)
            np.testing.assert_array_equal(labels.confidence, take.utterance.visible.astype(float))
            assert a.read_labels(take.take_id) is None  # truth is never handed out by default
            assert curves.start_ns == SESSION_START_NS + round(take.start_s * 1e9)


def test_refuses_to_overwrite_and_rejects_bad_arguments(written, capsys):
    code = _simulate_male_at_200x(written, "--reps", "1", "--items", "1")
    assert code == 3 and "never overwritten" in capsys.readouterr().err
    assert toolkit(["simulate-corpus", "--speed", "150", "--out", str(written / "x")]) == 3
    assert toolkit(["simulate-corpus", "--items", "aXa", "--out", str(written / "y")]) == 3
    with pytest.raises(SystemExit) as info:
        toolkit(["simulate-corpus", "--speaker", "robot", "--out", str(written / "z")])
    assert info.value.code == 2


def test_an_error_half_way_leaves_neither_file_and_the_rerun_writes_both(
    tmp_path, monkeypatch, capsys
):
    """The analysis file fails after the raw file is written (the disk is full): exit 1 with
    the system's reason, neither file is left (nor any temporary file), so the same command
    run again writes both."""
    from visemecap.toolkit import simulated_session

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device")

    written = simulated_session.write_analysis_file
    monkeypatch.setattr(simulated_session, "write_analysis_file", broken)
    args = ("--reps", "1", "--items", "aNa")
    assert _simulate_male_at_200x(tmp_path, *args) == 1
    assert "error: No space left on device" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(".lock")) == []
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]
    monkeypatch.setattr(simulated_session, "write_analysis_file", written)
    assert _simulate_male_at_200x(tmp_path, *args) == 0
    names = sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(".lock"))
    assert names == ["male-200spm.analysis.h5", "male-200spm.h5"]
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]
    with RawSession.open(tmp_path / "male-200spm.h5") as s:
        assert len(s.takes) > 0

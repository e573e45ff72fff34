"""toolkit reconstruct on tracked sessions: PC curves against the speaker's truth, bad input."""

import ezc3d
import numpy as np
import pytest

from visemecap.calibration.model import save_camera_model
from visemecap.simulators.tracked_session import write_tracked_session
from visemecap.simulators.virtual_camera import default_sim_rig
from visemecap.toolkit.analysis_file import AnalysisFile, Labels
from visemecap.toolkit.cli import main as toolkit


def _reconstruct(session, calibration, out, *args: str) -> int:
    """Exit code of ``toolkit reconstruct SESSION --calibration CALIBRATION --out OUT ARGS...``."""
    return toolkit(
        ["reconstruct", str(session), "--calibration", str(calibration), "--out", str(out), *args]
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("recon")
    rig = default_sim_rig()
    calib = save_camera_model(rig, tmp / "calib.toml")
    tracked = write_tracked_session(
        tmp / "session.h5", rig, "female", 100, items="aNa,oBe", blind_camera_in="vcv-oBe-r01"
    )
    return tmp, calib, tracked


@pytest.fixture(scope="module")
def reconstructed(recorded):
    """The reconstruction of the recorded session: (analysis path, exit code, stdout)."""
    import contextlib
    import io

    tmp, calib, tracked = recorded
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = _reconstruct(tracked.path, calib, tmp / "a.h5", "--c3d", str(tmp / "c3d"))
    return tmp / "a.h5", code, buf.getvalue()


def test_reconstructed_pcs_match_the_speaker_truth(recorded, reconstructed):
    tmp, calib, tracked = recorded
    _, code, out = reconstructed
    assert code == 0
    assert "flagged: vcv-oBe-r01: camera 1 recorded no frames" in out
    by_id = {t.take_id: t for t in tracked.session.takes}
    with AnalysisFile.open(tmp / "a.h5") as a:
        ids = a.takes()
        assert "vcv-oBe-r01" not in ids and "vcv-aNa-r01" in ids and len(ids) == 15
        for take_id in ("vcv-aNa-r01", "static-a", "static-B"):
            curves = a.read_take(take_id)
            utt = by_id[take_id].utterance
            truth = np.stack(
                [np.interp(curves.times_s, utt.times_s, utt.pcs[:, j]) for j in range(7)], 1
            )
            ok = np.isfinite(curves.pcs).all(1)
            assert ok.mean() > 0.97
            rms = np.sqrt(np.mean((curves.pcs[ok] - truth[ok]) ** 2, axis=0))
            # mm at 0.1 px detection noise: PC1 within 2 % of its ~12 mm range
            assert rms[0] < 0.25 and rms.max() < 0.4, (take_id, rms)
            assert curves.quality["points_rejected_reprojection"] == 0
    c3d = ezc3d.c3d(str(tmp / "c3d" / "vcv-aNa-r01.c3d"))
    assert c3d["data"]["points"].shape[:2] == (4, 29)
    assert c3d["parameters"]["POINT"]["RATE"]["value"][0] == 300


def _export_markers(analysis, *args: str) -> int:
    """Exit code of ``toolkit export ANALYSIS --what markers ARGS...``."""
    return toolkit(["export", str(analysis), "--what", "markers", *args])


def test_markers_export_csv_and_c3d(reconstructed, tmp_path):
    ana, code, _ = reconstructed
    assert code == 0
    assert _export_markers(ana, "--take", "static-a", "--out", str(tmp_path / "m.csv")) == 0
    lines = (tmp_path / "m.csv").read_text().splitlines()
    assert lines[0] == "take_id,time_s,marker,x_mm,y_mm,z_mm"
    assert lines[1].startswith("static-a,") and "upper_lip_mid" in (tmp_path / "m.csv").read_text()
    with AnalysisFile.open(ana) as a:
        c = a.read_take("static-a")
    assert len(lines) - 1 == int(np.isfinite(c.markers3d).all(axis=2).sum())
    assert _export_markers(ana, "--format", "c3d", "--out", str(tmp_path / "c3d")) == 0
    assert len(list((tmp_path / "c3d").glob("*.c3d"))) == 15
    assert toolkit(["export", str(ana), "--what", "pcs", "--format", "c3d"]) == 2  # usage


def test_calibration_of_another_size_is_refused(recorded, tmp_path, capsys):
    _, _, tracked = recorded
    calib = save_camera_model(default_sim_rig(width=640, height=480), tmp_path / "c.toml")
    code = _reconstruct(tracked.path, calib, tmp_path / "a.h5")
    assert code == 3 and "calibrate at the recording resolution" in capsys.readouterr().err


def test_session_without_takes_is_refused(tmp_path, capsys):
    from visemecap.rig.session_file import RawSessionWriter, SessionMetadata

    rig = default_sim_rig()
    with RawSessionWriter.create(
        tmp_path / "empty.h5", SessionMetadata("e", "x", 100, "", "0", True)
    ) as w:
        for cam in rig.cameras:
            w.add_camera(cam.name, "sim:x", 512, 384, 300.0, ["a"], False)
    calib = save_camera_model(rig, tmp_path / "c.toml")
    code = _reconstruct(tmp_path / "empty.h5", calib, tmp_path / "a.h5")
    assert code == 3 and "no complete takes" in capsys.readouterr().err


def test_an_existing_analysis_file_is_replaced_only_with_force(recorded, reconstructed, tmp_path):
    import shutil

    _, calib, tracked = recorded
    ana, code, _ = reconstructed
    assert code == 0
    out = tmp_path / "a.h5"
    shutil.copyfile(ana, out)
    with AnalysisFile.open(out, "r+") as a:  # mark the old file: a manual label
        a.write_labels("static-a", Labels(["a"], np.array([0.5]), "manual", np.ones(1)))
    assert _reconstruct(tracked.path, calib, out) == 3
    with AnalysisFile.open(out) as a:
        assert "manual" in a.label_sources("static-a")
    assert _reconstruct(tracked.path, calib, out, "--force", "--quiet") == 0
    with AnalysisFile.open(out) as a:  # a new file: the mark is gone, the takes are back
        assert "manual" not in a.label_sources("static-a") and len(a.takes()) == 15
    # never onto the session it reads, --force or not
    before = tracked.path.read_bytes()
    assert _reconstruct(tracked.path, calib, tracked.path, "--force") == 3
    assert tracked.path.read_bytes() == before

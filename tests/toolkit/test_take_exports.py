"""Per-take exports of a reconstructed session: C3D in the head-fixed Z-up frame with the viseme
instants as events and the triangulation residuals (read by ezc3d), Rhubarb mouth cues and the
glTF face animation of the take's PCs; the marker order and residuals in the analysis file
(read with h5py)."""

import csv
import json

import cv2
import ezc3d
import h5py
import numpy as np
import pytest

from tests.node_readers import run_reader
from tests.toolkit import test_reconstruct_cli
from visemecap.face_model import load_default_face_model
from visemecap.simulators.speaker import SyntheticSpeaker
from visemecap.simulators.virtual_camera import default_sim_rig
from visemecap.toolkit.analysis_file import AnalysisFile, Labels
from visemecap.toolkit.cli import main
from visemecap.toolkit.mouth_cues import SHAPES
from visemecap.toolkit.reconstruction.pipeline import residual_mm
from visemecap.toolkit.reconstruction.triangulation import triangulate_pair

TAKE = "vcv-aNa-r01"
recorded = test_reconstruct_cli.recorded  # the module's fixtures, shared
reconstructed = test_reconstruct_cli.reconstructed


@pytest.fixture(scope="module")
def labelled(recorded, reconstructed):
    """The reconstruction with manual labels at the speaker's true instants: (analysis path,
    tracked session)."""
    _tmp, _calib, tracked = recorded
    path, code, _ = reconstructed
    assert code == 0
    by_id = {t.take_id: t for t in tracked.session.takes}
    with AnalysisFile.open(path, "r+") as a:
        for tid in a.takes():
            utt = by_id[tid].utterance
            n = len(utt.sequence)
            a.write_labels(
                tid, Labels(list(utt.sequence), np.asarray(utt.instants_s), "manual", np.ones(n))
            )
    return path, tracked


def export(analysis, *args) -> int:
    return main(["export", str(analysis), *args])


def test_marker_order_and_residuals_are_datasets_of_the_analysis_file(labelled):
    path, _ = labelled
    model = load_default_face_model()
    with h5py.File(path, "r") as f:
        index = {r["take_id"].decode(): (r["start"], r["count"]) for r in f["marker_names/index"]}
        s, n = index[TAKE]
        names = [x.decode() for x in f["marker_names/name"][s : s + n]]
        assert sorted(names) == sorted(model.marker_names) and n == f["markers3d/xyz_mm"].shape[1]
        s, n = {
            r["take_id"].decode(): (r["start"], r["count"]) for r in f["marker_residuals/index"]
        }[TAKE]
        res = f["marker_residuals/residual_mm"][s : s + n]
        xyz = f["markers3d/xyz_mm"][s : s + n]
    seen = np.isfinite(xyz).all(axis=2)
    assert np.array_equal(np.isfinite(res), seen)
    # 0.1 px detection noise at ~600 mm: a few hundredths of a millimetre
    assert 0.005 < np.median(res[seen]) < 0.1
    with AnalysisFile.open(path) as a:
        c = a.read_take(TAKE)
        assert list(c.marker_names) == names


def test_residual_is_the_reprojection_error_at_the_points_depth():
    """residual_mm = the triangulation's RMS reprojection error (px; checked against OpenCV in
    test_reconstruction.py) times the mean over the two cameras of depth / focal length (the
    depth from OpenCV's rotation of the point into each camera); 0 where cleaning filled the
    sample, NaN where it is missing."""
    rig = default_sim_rig()
    rng = np.random.default_rng(3)
    speaker = SyntheticSpeaker("female", seed=1)
    X = speaker.speak_static("a").markers_world[0]  # (29, 3) mm, a face in front of the rig
    px = [cam.project(X) + rng.normal(0, 0.5, X.shape[:1] + (2,)) for cam in rig.cameras]
    tri = triangulate_pair(rig, px[0], px[1], max_reprojection_px=np.inf)
    points = tri.points.copy()
    points[:3] = np.nan  # not triangulated ...
    cleaned = tri.points.copy()  # ... but filled by cleaning
    cleaned[3:5] = np.nan  # still missing
    got = residual_mm(rig, points, tri.reprojection_px, cleaned)
    scale = np.zeros(len(X))
    for cam in rig.cameras:
        depth = (cv2.Rodrigues(cam.rotation)[0] @ tri.points.T)[2] + cam.translation[2]
        scale += depth / (0.5 * (cam.matrix[0, 0] + cam.matrix[1, 1])) / 2
    assert 400 < depth.min() and depth.max() < 900  # mm: the face is where the rig looks
    np.testing.assert_allclose(got[5:], tri.reprojection_px[5:] * scale[5:], rtol=1e-9)
    assert (got[:3] == 0).all() and np.isnan(got[3:5]).all()
    assert 0.01 < np.median(got[5:]) < 0.5  # 0.5 px noise: tenths of a millimetre


def test_c3d_is_head_fixed_z_up_with_events_and_residuals(labelled, tmp_path):
    path, tracked = labelled
    model = load_default_face_model()
    out = tmp_path / "c3d"
    assert (
        export(path, "--what", "markers", "--format", "c3d", "--out", str(out), "--take", TAKE) == 0
    )
    c3d = ezc3d.c3d(str(out / f"{TAKE}.c3d"))
    par = c3d["parameters"]
    assert (par["POINT"]["X_SCREEN"]["value"], par["POINT"]["Y_SCREEN"]["value"]) == (
        ["+X"],
        ["+Z"],
    )
    assert "Z up" in par["VISEMECAP"]["AXES"]["value"][0]
    names = list(par["POINT"]["LABELS"]["value"])
    with AnalysisFile.open(path) as a:
        c = a.read_take(TAKE)
        lab = a.read_labels(TAKE)
    # events: the manual labels, times from the first frame
    assert list(par["EVENT"]["LABELS"]["value"]) == lab.visemes
    minutes, seconds = par["EVENT"]["TIMES"]["value"]
    np.testing.assert_allclose(60 * minutes + seconds, lab.times_s - c.times_s[0], atol=1e-5)
    assert set(par["EVENT"]["CONTEXTS"]["value"]) == {"General"}
    # residuals: the analysis file's, on C3D's 0.01 mm grid; -1 where a marker is missing
    res = c3d["data"]["meta_points"]["residuals"][0].T  # (frames, markers)
    valid = np.isfinite(c.markers3d).all(axis=2)
    r = c.marker_residual_mm[valid]
    np.testing.assert_allclose(res[valid], np.where(r > 0, np.maximum(r, 0.01), 0), atol=0.0051)
    assert (res[valid][r > 0] >= 0.0099).all()  # measured, never 0 (C3D's "interpolated")
    assert (res[~valid] == -1).all()
    # axes: the speaker's true head-frame markers turned Z-up. Their face is the model's scaled
    # by s about the model's origin, so fitting their rigid markers onto the model's leaves the
    # offset (1 - s) x the rigid markers' centroid.
    pts = c3d["data"]["points"][:3].transpose(2, 1, 0)
    utt = {t.take_id: t for t in tracked.session.takes}[TAKE].utterance
    head = utt.markers_head[:, [list(model.marker_names).index(n) for n in names]]
    truth = np.stack(
        [
            np.interp(c.times_s, utt.times_s, head[:, m, k])
            for m in range(len(names))
            for k in range(3)
        ],
        1,
    ).reshape(len(c.times_s), len(names), 3)
    s = utt.speaker.preset.face_scale
    truth = truth + (1 - s) * model.rigid_points.mean(axis=0)
    z_up = np.stack([truth[..., 0], -truth[..., 2], truth[..., 1]], -1)  # X=x, Y=-z, Z=y
    err = np.linalg.norm(pts - z_up, axis=2)
    rigid = [names.index(n) for n in model.rigid_marker_names]
    # 0.1 px detection noise: the rigid markers within 0.15 mm RMS (0.5 mm at worst); the moving
    # lips and jaw carry the reconstruction's own error too (camera 1 resampled across fast
    # movements): median 0.4 mm
    rms_rigid = np.sqrt(np.nanmean(err[:, rigid] ** 2))
    assert rms_rigid < 0.15 and np.nanmax(err[:, rigid]) < 0.5, rms_rigid
    assert np.nanmedian(err) < 0.8, np.nanmedian(err)
    forehead, chin = names.index("forehead_mid"), names.index("chin_mid")
    assert np.nanmedian(pts[:, forehead, 2] - pts[:, chin, 2]) > 50


def test_c3d_frame_camera_keeps_the_reconstructed_axes(labelled, tmp_path):
    path, _ = labelled
    out = tmp_path / "cam"
    args = ("--what", "markers", "--format", "c3d", "--frame", "camera", "--out", str(out))
    assert export(path, *args, "--take", TAKE) == 0
    c3d = ezc3d.c3d(str(out / f"{TAKE}.c3d"))
    assert c3d["parameters"]["POINT"]["Y_SCREEN"]["value"] == ["-Y"]
    with AnalysisFile.open(path) as a:
        c = a.read_take(TAKE)
    pts = c3d["data"]["points"][:3].transpose(2, 1, 0)
    np.testing.assert_allclose(pts, c.markers3d, atol=1e-3)
    # an existing file is not replaced without --force
    assert export(path, *args, "--take", TAKE) == 3
    assert export(path, *args, "--take", TAKE, "--force") == 0


def test_takes_export_rhubarb_cues_and_gltf(labelled, tmp_path):
    path, _ = labelled
    assert (
        export(path, "--what", "labels", "--format", "rhubarb-tsv", "--out", str(tmp_path / "tsv"))
        == 0
    )
    assert (
        export(
            path,
            "--what",
            "labels",
            "--format",
            "rhubarb-json",
            "--out",
            str(tmp_path / "js"),
            "--take",
            TAKE,
        )
        == 0
    )
    with AnalysisFile.open(path) as a:
        c, lab = a.read_take(TAKE), a.read_labels(TAKE)
        assert sorted(p.stem for p in (tmp_path / "tsv").iterdir()) == sorted(a.takes())
    rows = list(csv.reader((tmp_path / "tsv" / f"{TAKE}.tsv").open(), delimiter="\t"))
    shapes = [SHAPES[v] for v in lab.visemes]
    merged = [s for i, s in enumerate(shapes) if i == 0 or s != shapes[i - 1]]
    assert [r[1] for r in rows] == ["X", *merged, "X"]
    doc = json.loads((tmp_path / "js" / f"{TAKE}.json").read_text())
    assert [q["value"] for q in doc["mouthCues"]] == [r[1] for r in rows]
    assert doc["mouthCues"][-1]["end"] == pytest.approx(c.times_s[-1] - c.times_s[0], abs=0.005)
    # the take's PCs driving the face mesh, read back by three.js
    assert (
        export(
            path, "--what", "pcs", "--format", "gltf", "--out", str(tmp_path / "g"), "--take", TAKE
        )
        == 0
    )
    g = run_reader("read_gltf.mjs", tmp_path / "g" / f"{TAKE}.glb")
    model = load_default_face_model()
    ok = np.isfinite(c.pcs).all(axis=1)
    np.testing.assert_allclose(g["times"], c.times_s[ok] - c.times_s[ok][0], atol=1e-5)
    weights = np.array(g["values"]).reshape(-1, 7)
    np.testing.assert_allclose(weights * model.pc_sdev, c.pcs[ok], atol=1e-4)


def test_per_take_formats_say_what_they_export(labelled, tmp_path, capsys):
    path, _ = labelled
    # a format that does not fit --what is a usage error (exit 2, docs/cli.md)
    assert export(path, "--what", "pcs", "--format", "rhubarb-tsv", "--out", str(tmp_path)) == 2
    assert "--format rhubarb-tsv exports --what labels" in capsys.readouterr().err


def test_per_take_files_are_never_written_through_a_link(labelled, tmp_path, capsys):
    path, _ = labelled
    out = tmp_path / "cues"
    out.mkdir()
    target = tmp_path / "precious.tsv"
    target.write_text("precious")
    (out / f"{TAKE}.tsv").symlink_to(target)
    args = ("--what", "labels", "--format", "rhubarb-tsv", "--out", str(out), "--take", TAKE)
    assert export(path, *args, "--force") == 3
    assert "symbolic link" in capsys.readouterr().err
    assert target.read_text() == "precious"

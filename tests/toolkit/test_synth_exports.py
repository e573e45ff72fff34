"""``toolkit synth --cues/--c3d/--gltf``: what animators take from a synthesised word, each file
read back by a reader this project did not write (csv/json for Rhubarb's text formats, ezc3d,
three.js's GLTFLoader, the Khronos glTF-Validator, trimesh)."""

import csv
import json

import ezc3d
import numpy as np
import pytest
from scipy.interpolate import BSpline

from tests.node_readers import run_reader
from tests.toolkit import test_synthesis_cli
from visemecap.face_model import load_default_face_model
from visemecap.toolkit.cli import main
from visemecap.toolkit.mouth_cues import SHAPES

library_json = test_synthesis_cli.library_json  # the module's fixture, shared
synth_word = test_synthesis_cli.synth_word
FPS = 60.0
WORD = ["D", "a", "N", "a", "D"]


@pytest.fixture(scope="module")
def synthesised(library_json, tmp_path_factory):
    """DaNaD under experiment 9 with every animation output; (folder, curve document)."""
    tmp = tmp_path_factory.mktemp("synth")
    outs = {
        "--out": tmp / "curve.json",
        "--cues": tmp / "cues.tsv",
        "--c3d": tmp / "markers.c3d",
        "--gltf": tmp / "face.glb",
    }
    args = [x for kv in outs.items() for x in (kv[0], str(kv[1]))]
    assert (
        synth_word(library_json, 9, "--speed", "100", "--gamma", "auto", "--fps", str(FPS), *args)
        == 0
    )
    return tmp, json.loads((tmp / "curve.json").read_text())


def curve_at(doc, t):
    """The synthesised PCs at ``t`` (s), (n, 7), evaluated with SciPy from the curve file."""
    knots = np.array(doc["knots"])
    return np.stack(
        [BSpline(knots, np.array(c), doc["degree"])(t) for c in doc["control_points"]], 1
    )


def test_rhubarb_tsv_and_json_follow_the_targets(synthesised, library_json, tmp_path):
    tmp, doc = synthesised
    times = np.array(doc["targets"]["times_s"])
    rows = list(csv.reader((tmp / "cues.tsv").open(), delimiter="\t"))
    starts = [float(r[0]) for r in rows]
    assert starts == sorted(starts) and starts[0] == 0 and rows[-1][1] == "X"
    assert [r[1] for r in rows] == ["X"] + [SHAPES[v] for v in WORD] + ["X"]
    for (s, _), (e, _), t in zip(rows[1:], rows[2:], times):
        assert float(s) < t < float(e)
    # the same cues as Rhubarb's JSON, chosen by --format
    assert (
        synth_word(
            library_json,
            9,
            "--speed",
            "100",
            "--gamma",
            "auto",
            "--cues",
            str(tmp_path / "c.txt"),
            "--format",
            "rhubarb-json",
        )
        == 0
    )
    cues = json.loads((tmp_path / "c.txt").read_text())["mouthCues"]
    assert [c["value"] for c in cues] == [r[1] for r in rows]
    assert [c["start"] for c in cues] == starts  # the TSV lines are the cues' starts
    assert cues[-1]["end"] == pytest.approx(doc["domain_s"][1], abs=0.005)
    for a, b in zip(cues, cues[1:]):
        assert a["end"] == b["start"]


def test_c3d_holds_the_face_models_markers_z_up_with_the_targets_as_events(synthesised):
    tmp, doc = synthesised
    model = load_default_face_model()
    c3d = ezc3d.c3d(str(tmp / "markers.c3d"))
    par = c3d["parameters"]
    assert list(par["POINT"]["LABELS"]["value"]) == list(model.marker_names)
    assert par["POINT"]["RATE"]["value"][0] == FPS and par["POINT"]["UNITS"]["value"] == ["mm"]
    assert (par["POINT"]["X_SCREEN"]["value"], par["POINT"]["Y_SCREEN"]["value"]) == (
        ["+X"],
        ["+Z"],
    )
    assert "Z up" in par["VISEMECAP"]["AXES"]["value"][0]
    assert list(par["EVENT"]["LABELS"]["value"]) == WORD
    minutes, seconds = par["EVENT"]["TIMES"]["value"]
    np.testing.assert_allclose(60 * minutes + seconds, doc["targets"]["times_s"], atol=1e-6)
    pts = c3d["data"]["points"][:3].transpose(2, 1, 0)  # (frames, markers, 3)
    t = np.arange(pts.shape[0]) / FPS
    truth = model.markers_from_pcs(curve_at(doc, t))  # face-model frame: x left, y up, z forward
    # Z-up: X = x (speaker's left), Y = -z (backwards), Z = y (up)
    np.testing.assert_allclose(
        pts, np.stack([truth[..., 0], -truth[..., 2], truth[..., 1]], -1), atol=1e-3
    )
    name = {n: i for i, n in enumerate(model.marker_names)}
    assert (pts[:, name["forehead_mid"], 2] > pts[:, name["chin_mid"], 2] + 50).all()  # up
    assert (pts[:, name["corner_l"], 0] > pts[:, name["corner_r"], 0]).all()  # left is +X
    assert (pts[:, name["upper_lip_mid"], 1] < pts[:, name["jaw_l"], 1]).all()  # face looks -Y


def test_gltf_morph_animation_reads_back_in_three_js_and_validates(
    synthesised, library_json, tmp_path
):
    tmp, doc = synthesised
    model = load_default_face_model()
    g = run_reader("read_gltf.mjs", tmp / "face.glb")
    assert g["track"].endswith(".morphTargetInfluences") and g["relative"]
    assert g["names"] == {f"pc{k + 1}": k for k in range(7)}
    times = np.array(g["times"])
    np.testing.assert_allclose(times, np.arange(len(times)) / FPS, atol=1e-5)
    weights = np.array(g["values"]).reshape(len(times), 7)
    base = np.array(g["position"]).reshape(-1, 3)
    targets = np.array(g["targets"]).reshape(7, -1, 3)
    assert np.array_equal(np.array(g["index"]).reshape(-1, 3), model.triangles)
    meshes = base + np.einsum("nk,kvc->nvc", weights, targets)  # metres
    truth = model.reconstruct(curve_at(doc, times)) / 1000.0
    assert np.abs(meshes - truth).max() < 2e-6  # float32 storage: 2 µm on a ~0.1 m face
    report = run_reader("validate_gltf.mjs", tmp / "face.glb")
    assert report["issues"]["numErrors"] == 0 and report["issues"]["numWarnings"] == 0
    assert report["info"]["hasMorphTargets"] and report["info"]["animationCount"] == 1
    # the JSON flavour, buffer embedded: valid too, and trimesh reads its base mesh
    gltf = tmp_path / "face.gltf"
    assert (
        synth_word(library_json, 9, "--speed", "100", "--gamma", "auto", "--gltf", str(gltf)) == 0
    )
    report = run_reader("validate_gltf.mjs", gltf)
    assert report["issues"]["numErrors"] == 0 and report["issues"]["numWarnings"] == 0
    import trimesh

    mesh = trimesh.load(gltf, force="mesh", process=False)
    np.testing.assert_allclose(mesh.vertices, model.pc_mean.reshape(-1, 3) / 1000.0, atol=1e-7)
    assert np.array_equal(mesh.faces, model.triangles)


def test_face_outputs_need_the_seven_pcs_of_a_library(tmp_path, capsys):
    targets = tmp_path / "t.csv"
    targets.write_text("time_s,centre,min,max\n0.2,1,0,2\n0.6,3,2,4\n1.0,1,0,2\n")
    code = main(["synth", "--targets", str(targets), "--c3d", str(tmp_path / "m.c3d")])
    assert code == 3 and "needs all 7 PCs" in capsys.readouterr().err
    assert not (tmp_path / "m.c3d").exists()
    code = main(["synth", "--targets", str(targets), "--cues", str(tmp_path / "c.tsv")])
    assert code == 3 and "--cues needs viseme names" in capsys.readouterr().err
    labelled = tmp_path / "l.csv"
    labelled.write_text("time_s,centre,min,max,label\n0.2,1,0,2,D\n0.6,3,2,4,a\n1.0,1,0,2,D\n")
    assert main(["synth", "--targets", str(labelled), "--cues", str(tmp_path / "c.tsv")]) == 0
    rows = [r.split("\t") for r in (tmp_path / "c.tsv").read_text().splitlines()]
    assert [shape for _, shape in rows] == ["B", "D", "B", "X"]  # the curve starts at D

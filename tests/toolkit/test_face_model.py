"""The shipped face model and user OBJ models."""

import numpy as np
import pytest

from visemecap.errors import ConfigError, InputError
from visemecap.face_model import FaceModel, load_default_face_model


@pytest.fixture(scope="module")
def model():
    return load_default_face_model()


def test_default_model_layout(model):
    assert 200 <= model.n_vertices <= 800
    assert 20 <= model.n_mesh_markers <= 30
    assert len(set(model.marker_vertices.tolist())) == model.n_mesh_markers
    assert len(model.rigid_marker_names) >= 4
    assert len(model.poses) == 17 and "neutral" in model.poses


def test_pca_keeps_seven_orthonormal_components_that_span_the_poses(model):
    assert model.pcs.shape == (7, model.n_vertices * 3)
    np.testing.assert_allclose(model.pcs @ model.pcs.T, np.eye(7), atol=1e-10)
    assert model.explained_variance_ratio.sum() > 0.995
    assert np.all(np.diff(model.explained_variance_ratio) <= 0)
    for name, verts in model.poses.items():
        err = np.abs(model.reconstruct(model.project(verts)) - verts).max()
        assert err < 0.5, name  # mm: the 7 kept PCs reproduce every pose to half a millimetre


def test_pc_orientation_and_units(model):
    neutral = model.project(model.neutral)
    assert np.all(neutral <= 0)
    # opening the mouth raises PC1; coefficients are RMS vertex displacement in mm
    assert model.project(model.poses["a"])[0] > model.project(model.poses["B"])[0] + 5
    d = model.poses["a"] - model.neutral
    rms = np.sqrt(np.mean(np.sum(d**2, axis=1)))
    assert np.linalg.norm(model.project(model.poses["a"]) - neutral) == pytest.approx(rms, rel=0.05)


def test_markers_from_pcs_match_reconstructed_mesh(model):
    pcs = model.project(model.poses["o"])
    mesh = model.reconstruct(pcs)
    np.testing.assert_allclose(
        model.markers_from_pcs(pcs), model.markers_from_vertices(mesh), atol=1e-9
    )


def test_obj_round_trip(tmp_path, model):
    model.write_obj(tmp_path / "face")
    loaded = FaceModel.from_obj(tmp_path / "face")
    assert loaded.marker_names == model.marker_names
    np.testing.assert_allclose(loaded.neutral, model.neutral, atol=1e-5)
    for name, verts in model.poses.items():
        np.testing.assert_allclose(loaded.project(verts), model.project(verts), atol=1e-4)


def test_bad_user_models(tmp_path, model):
    folder = model.write_obj(tmp_path / "face")
    (folder / "a.obj").write_text("v 1 2 3\nf 1 1 1\n")
    with pytest.raises(InputError, match="vertices, but neutral.obj has"):
        FaceModel.from_obj(folder)
    (folder / "a.obj").write_text("v 1 two 3\n")
    with pytest.raises(InputError, match=r"a.obj:1: malformed OBJ"):
        FaceModel.from_obj(folder)
    model.write_obj(folder)
    (folder / "markers.toml").write_text('[markers]\nlip = 3\n[rigid_markers]\nf = [0, 0, 0]\n')
    with pytest.raises(ConfigError, match="rigid_markers"):
        FaceModel.from_obj(folder)
    with pytest.raises(InputError, match="no neutral.obj"):
        FaceModel.from_obj(tmp_path)


@pytest.mark.parametrize(
    "text,key",
    [
        ("[markers]\nlip = 3\n[rigid_markers]\nf = [0, 0, 0]\n", "rigid_markers"),
        ("[markers]\n[rigid_markers]\n", "markers"),
        ("[markers]\nlip = -1\n", "markers.lip"),
        ("[markers]\nlip = 99999999\n", "markers.lip"),
        (
            "[markers]\nlip = 3\n[rigid_markers]\n"
            "f = [0, nan, 0]\ng = [1, 0, 0]\nh = [0, 1, 0]\ni = [0, 0, 1]\n",
            "rigid_markers.f[1]",
        ),
        ("[markers]\nlip = 3\n[rigid_marker]\nf = [0, 0, 0]\n", "rigid_marker"),
    ],
)
def test_bad_marker_layout_names_the_key(tmp_path, model, text, key):
    folder = model.write_obj(tmp_path / "face")
    layout = (folder / "markers.toml").read_text()
    rigid = layout[layout.index("[rigid_markers]") :]
    if "[rigid_markers]" not in text and "[rigid_marker]" not in text:
        text += rigid
    (folder / "markers.toml").write_text(text)
    with pytest.raises(ConfigError) as exc:
        FaceModel.from_obj(folder)
    assert exc.value.key == key and str(folder / "markers.toml") in str(exc.value)


def test_marker_layout_that_is_not_utf8_is_a_config_error(tmp_path, model):
    folder = model.write_obj(tmp_path / "face")
    (folder / "markers.toml").write_bytes(b'name = "\xe9"\n')
    with pytest.raises(ConfigError, match="not UTF-8"):
        FaceModel.from_obj(folder)

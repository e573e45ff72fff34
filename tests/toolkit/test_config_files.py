"""The one TOML reader: typed tables, key paths in errors, refused typos, generated docs."""

from pathlib import Path

import pytest

from visemecap.config_files import (
    Table,
    choice,
    decode_table,
    doc_tables,
    flag,
    integer,
    invalid,
    key_rows,
    load_toml,
    number,
    pair,
    text,
)
from visemecap.errors import ConfigError, InputError

DOCS = Path(__file__).parents[2] / "docs"


class Lens(Table):
    focal_mm: number(0, 1000, "focal length, mm", above=True) = 8.0


class Cam(Table):
    name: text("camera name")
    fps: number(1, 2000, "frame rate") = 300.0
    mode: choice("free", "external", doc="trigger") = "free"
    size: pair(integer(1, 16384), "[width, height], px") = (512, 384)
    lens: Lens = Lens()
    gains: dict[str, number(0, 10)] = {}


class Rig(Table):
    cameras: tuple[Cam, ...] = ()
    fsync: flag("fsync") = True

    def __post_init__(self):
        if len({c.name for c in self.cameras}) != len(self.cameras):
            invalid("cameras", "unique camera names", [c.name for c in self.cameras])


def _err(doc) -> ConfigError:
    with pytest.raises(ConfigError) as exc:
        decode_table(doc, Rig, "rig.toml")
    return exc.value


def test_defaults_and_types():
    r = decode_table({"cameras": [{"name": "a", "fps": 60}]}, Rig)
    assert r.cameras[0].fps == 60.0 and isinstance(r.cameras[0].fps, float)
    assert r.cameras[0].size == (512, 384) and r.cameras[0].lens.focal_mm == 8.0 and r.fsync


@pytest.mark.parametrize(
    "doc,key,fragment",
    [
        ({"cameras": [{"name": "a"}, {"name": "b", "fps": 0}]}, "cameras[1].fps", "1 to 2,000"),
        ({"cameras": [{"name": "b", "fps": float("nan")}]}, "cameras[0].fps", "got nan"),
        ({"cameras": [{"name": "b", "fps": float("inf")}]}, "cameras[0].fps", "got inf"),
        ({"cameras": [{"name": "b", "fps": True}]}, "cameras[0].fps", "a number"),
        ({"cameras": [{"name": "b", "fpz": 1}]}, "cameras[0].fpz", "unknown key"),
        ({"cameras": [{"fps": 1}]}, "cameras[0].name", "missing"),
        ({"cameras": [{"name": "b", "mode": "x"}]}, "cameras[0].mode", '"external", "free"'),
        ({"cameras": [{"name": "b", "size": [1]}]}, "cameras[0].size", "[integer, integer]"),
        ({"cameras": [{"name": "b", "size": [1, 0]}]}, "cameras[0].size[1]", "1 to 16,384"),
        ({"cameras": [{"name": "b", "lens": {"focal_mm": 0}}]}, "cameras[0].lens.focal_mm", "> 0"),
        ({"cameras": [{"name": "b", "gains": {"r": 1, "g": 11}}]}, "cameras[0].gains.g", "0 to"),
        ({"cameras": [{"name": "a"}, {"name": "a"}]}, "cameras", "unique camera names"),
        ({"cameras": {}}, "cameras", "array of tables"),
        ({"fsync": "yes"}, "fsync", "true or false"),
    ],
)
def test_errors_name_the_key_path_what_was_wrong_and_what_is_allowed(doc, key, fragment):
    e = _err(doc)
    assert e.key == key and fragment in str(e) and str(e).startswith("rig.toml: key")


def test_unknown_key_lists_the_allowed_ones():
    e = _err({"camera": []})
    assert "one of the keys cameras, fsync" in str(e)


def test_file_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_toml(tmp_path / "none.toml", Rig)
    with pytest.raises(InputError, match="directory"):
        load_toml(tmp_path, Rig)
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"fsync = true\n# \xff\n")
    with pytest.raises(ConfigError, match=r"not UTF-8 \(byte 0xff on line 2\)"):
        load_toml(bad, Rig)
    bad.write_text("fsync = \n")
    with pytest.raises(ConfigError, match="not valid TOML") as exc:
        load_toml(bad, Rig)
    assert exc.value.key == "(file)"


def test_key_rows_flatten_the_declarations():
    rows = {r[0]: r for r in key_rows(Rig)}
    assert rows["cameras[].fps"] == ("cameras[].fps", "number", "300.0", "1 to 2,000", "frame rate")
    assert rows["cameras[].name"][2] == "required"
    assert rows["cameras[].lens.focal_mm"][3] == "> 0 and <= 1,000"
    assert rows["cameras[].mode"][3] == '"external" \\| "free"'
    assert rows["fsync"][1:3] == ("boolean", "true")


def test_generated_key_tables_in_the_docs_are_in_step():
    blocks = [(doc, *b) for doc in sorted(DOCS.glob("*.md")) for b in doc_tables(doc.read_text())]
    assert {b[1] for b in blocks} >= {
        "visemecap.rig.config:RigFile",
        "visemecap.corpus:VisemesFile",
        "visemecap.corpus:CorpusFile",
        "visemecap.corpus:ExperimentsFile",
        "visemecap.corpus:WordsFile",
        "visemecap.calibration.boards:AprilGridSpec",
        "visemecap.calibration.boards:CharucoSpec",
        "visemecap.calibration.boards:ChessboardSpec",
        "visemecap.face_model:MarkerLayout",
    }
    for doc, target, body, wanted in blocks:
        assert body == wanted, (
            f"{doc.name}: the key table of {target} is out of date; "
            f"run python -m visemecap.config_files docs/{doc.name}"
        )


def test_a_number_key_must_be_declared_with_finite_bounds():
    with pytest.raises(TypeError, match="finite"):
        number(0, float("inf"))
    with pytest.raises(TypeError, match="finite"):
        number(float("nan"), 1)

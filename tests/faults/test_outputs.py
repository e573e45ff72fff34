"""Outputs that never overwrite: `toolkit synth` refuses an existing --out/--csv/--plot
without --force, its own input, a symbolic link and two outputs naming one file, before any
work; with --force it replaces a file whole (written beside it, then renamed)."""

from __future__ import annotations

import json
import os

import pytest

from tests.toolkit.test_synthesis_cli import CSV
from visemecap.errors import InputError
from visemecap.outputs import check_outputs
from visemecap.toolkit.cli import main


@pytest.fixture
def targets(tmp_path):
    path = tmp_path / "targets.csv"
    path.write_text(CSV)
    return path


def _synth(targets, *args):
    return main(["synth", "--targets", str(targets), "--mu", "2e-6", *args])


def test_an_existing_output_is_kept_without_force_and_replaced_whole_with_it(
    targets, tmp_path, capsys
):
    out = tmp_path / "curve.json"
    out.write_text("precious")
    assert _synth(targets, "--out", str(out)) == 3
    assert "already exists; pass --force" in capsys.readouterr().err
    assert out.read_text() == "precious"
    assert _synth(targets, "--out", str(out), "--force") == 0
    assert json.loads(out.read_text())["pcs"] == ["value"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["curve.json", "targets.csv"]


@pytest.mark.parametrize("option", ["--out", "--csv", "--plot"])
def test_an_output_onto_its_own_input_is_refused_even_with_force(targets, option, capsys):
    assert _synth(targets, option, str(targets), "--force") == 3
    assert "is one of this command's inputs" in capsys.readouterr().err
    assert targets.read_text() == CSV


def test_an_input_reached_by_another_name_is_refused(targets, tmp_path, capsys):
    hard = tmp_path / "same.csv"
    os.link(targets, hard)
    dotted = tmp_path / "sub" / ".." / "targets.csv"
    (tmp_path / "sub").mkdir()
    for name in (hard, dotted):
        assert _synth(targets, "--csv", str(name), "--force") == 3
        assert "inputs" in capsys.readouterr().err
    assert targets.read_text() == CSV


def test_a_symlink_is_never_written_through(targets, tmp_path, capsys):
    victim = tmp_path / "session.h5"
    victim.write_bytes(b"\x89HDF\r\n\x1a\nraw")
    link = tmp_path / "curve.csv"
    link.symlink_to(victim)
    dangling = tmp_path / "new.csv"
    dangling.symlink_to(tmp_path / "nowhere.csv")
    for name in (link, dangling):
        assert _synth(targets, "--csv", str(name), "--force") == 3
        assert "symbolic link" in capsys.readouterr().err
    assert victim.read_bytes() == b"\x89HDF\r\n\x1a\nraw"
    assert not (tmp_path / "nowhere.csv").exists() and link.is_symlink()


def test_two_outputs_naming_one_file_and_a_missing_folder_are_refused(targets, tmp_path, capsys):
    same = tmp_path / "x.out"
    assert _synth(targets, "--out", str(same), "--csv", str(same)) == 3
    assert "outputs must differ" in capsys.readouterr().err
    assert _synth(targets, "--csv", str(tmp_path / "no" / "c.csv")) == 3
    assert "no such folder" in capsys.readouterr().err
    assert not same.exists()


def test_check_outputs_refuses_a_folder(tmp_path):
    with pytest.raises(InputError, match="not a regular file"):
        check_outputs({"--out": tmp_path}, force=True)
    check_outputs({"--out": tmp_path / "fresh.json", "--csv": None})  # fine: nothing there


def _raw_session(path):
    from visemecap.rig.session_file import RawSessionWriter, SessionMetadata

    meta = SessionMetadata(
        session_id="s",
        speaker="t",
        speed_spm=100.0,
        rig_config_toml="",
        software_version="test",
        simulated=True,
    )
    RawSessionWriter.create(path, meta).close()
    return path


def test_rig_export_never_writes_onto_its_session_or_through_a_link(tmp_path, capsys):
    from visemecap.rig.cli import main as rig_main

    session = _raw_session(tmp_path / "s.h5")
    before = session.read_bytes()
    args = ["export", str(session), "--what", "takes", "--force", "--out"]
    assert rig_main([*args, str(session)]) == 3
    assert "is one of this command's inputs" in capsys.readouterr().err
    link = tmp_path / "takes.csv"
    link.symlink_to(session)
    assert rig_main([*args, str(link)]) == 3
    assert "symbolic link" in capsys.readouterr().err
    assert session.read_bytes() == before
    assert rig_main([*args, str(tmp_path / "ok.csv")]) == 0
    assert (tmp_path / "ok.csv").read_text().startswith("take_id,")

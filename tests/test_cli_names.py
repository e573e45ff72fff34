"""Command names: the table of each program, and the old spellings kept for one release.

An old spelling prints one deprecation line on stderr and then behaves exactly as the new one:
same exit code, same standard output, same files.
"""

from __future__ import annotations

import importlib

import pytest

from tests.rig.test_inspect_export import _analysis
from visemecap.cli import resolve_aliases
from visemecap.rig import cli as rig_cli
from visemecap.toolkit import cli as toolkit_cli

BOARD = "aprilgrid_6x5_30mm"


@pytest.mark.parametrize("room", [rig_cli, toolkit_cli], ids=["rig", "toolkit"])
def test_every_listed_command_has_a_module_with_register(room):
    names = [c.name for c in room.COMMANDS]
    assert names == sorted(names) and len(set(names)) == len(names)
    for cmd in room.COMMANDS:
        module = importlib.import_module(f"{room.__name__}.{cmd.module}")
        assert callable(module.register), cmd.name


def test_top_level_help_lists_the_new_names_only(capsys):
    with pytest.raises(SystemExit) as stop:
        toolkit_cli.main(["--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    listed = {line.split()[0] for line in out.splitlines() if line.startswith("    ")}
    assert {c.name for c in toolkit_cli.COMMANDS} <= listed
    assert not {"calibrate", "label"} & listed


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["calibrate", "--board", "b"], ["calibration", "solve", "--board", "b"]),
        (["-v", "label", "a.h5"], ["-v", "labels", "auto", "a.h5"]),
        (["board", BOARD, "--out", "x.svg"], ["board", "render", BOARD, "--out", "x.svg"]),
        (["board", "render", BOARD], ["board", "render", BOARD]),  # already the new spelling
        (["board", "--help"], ["board", "--help"]),  # the group's own help
        (["board"], ["board"]),
        (["labels", "export", "a.h5"], ["labels", "export", "a.h5"]),
        (["visemes", "label"], ["visemes", "label"]),  # only the command word is an alias
    ],
)
def test_aliases_rewrite_only_the_old_command_words(argv, expected, capsys):
    assert resolve_aliases("toolkit", argv, toolkit_cli.ALIASES) == expected
    err = capsys.readouterr().err
    if argv == expected:
        assert err == ""
    else:
        assert err.count("\n") == 1 and "is deprecated" in err


def _run(capsys, argv):
    code = toolkit_cli.main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _notice(err: str, old: str, new: str) -> None:
    lines = err.splitlines()
    assert lines[0] == (
        f"toolkit: 'toolkit {old}' is deprecated and goes in the next release; use 'toolkit {new}'"
    )


def test_board_old_spelling_writes_the_same_file(tmp_path, capsys):
    new, old = tmp_path / "new.svg", tmp_path / "old.svg"
    code_new, out_new, err_new = _run(capsys, ["board", "render", BOARD, "--out", str(new)])
    code_old, out_old, err_old = _run(capsys, ["board", BOARD, "--out", str(old)])
    assert code_new == code_old == 0 and err_new == ""
    _notice(err_old, "board", "board render")
    assert out_old == out_new.replace(str(new), str(old))
    assert old.read_bytes() == new.read_bytes()


def test_calibrate_old_spelling_gives_the_same_help_and_error(tmp_path, capsys):
    for argv in (["calibration", "solve", "--help"], ["calibrate", "--help"]):
        with pytest.raises(SystemExit) as stop:
            toolkit_cli.main(argv)
        assert stop.value.code == 0
    out_old, err_old = capsys.readouterr()
    with pytest.raises(SystemExit):
        toolkit_cli.main(["calibration", "solve", "--help"])
    out_new = capsys.readouterr().out
    assert out_old == out_new + out_new and out_new.startswith("usage: toolkit calibration solve")
    _notice(err_old, "calibrate", "calibration solve")
    bad = ["--board", BOARD, "--out", str(tmp_path / "o.toml")]  # no views given: bad input
    code_new, _, err_new = _run(capsys, ["calibration", "solve", *bad])
    code_old, _, err_old = _run(capsys, ["calibrate", *bad])
    assert code_new == code_old == 3
    _notice(err_old, "calibrate", "calibration solve")
    assert err_old.splitlines()[1:] == err_new.splitlines()


def test_label_old_spelling_labels_the_same(tmp_path, capsys):
    for name in ("new", "old"):
        argv = ["simulate-corpus", "--out", str(tmp_path / name), "--reps", "1", "--items", "2"]
        assert toolkit_cli.main(argv + ["--plan", "vcv"]) == 0
    capsys.readouterr()
    ana = "female-100spm.analysis.h5"
    code_new, out_new, _ = _run(capsys, ["labels", "auto", str(tmp_path / "new" / ana)])
    code_old, out_old, err_old = _run(capsys, ["label", str(tmp_path / "old" / ana)])
    assert code_new == code_old == 0
    _notice(err_old, "label", "labels auto")
    assert out_old.replace("/old/", "/new/") == out_new and "labelled 2 takes" in out_new
    export = ["export", "--what", "labels", "--source", "auto"]
    _, csv_new, _ = _run(capsys, [*export, str(tmp_path / "new" / ana)])
    _, csv_old, _ = _run(capsys, [*export, str(tmp_path / "old" / ana)])
    assert csv_new == csv_old and csv_new.count("\n") > 2


def test_rig_inspect_of_an_analysis_file_hands_over_to_the_toolkit(tmp_path, capsys):
    path = tmp_path / "a.analysis.h5"
    _analysis(path)
    assert toolkit_cli.main(["inspect", str(path), "--takes"]) == 0
    new = capsys.readouterr()
    assert rig_cli.main(["inspect", str(path), "--takes"]) == 0
    old = capsys.readouterr()
    assert new.err == "" and old.out == new.out and "analysis file" in new.out
    assert old.err.splitlines() == [
        f"rig: 'rig inspect' of an analysis file is deprecated and goes in the next release; "
        f"use 'toolkit inspect {path}'"
    ]

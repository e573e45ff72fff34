"""Each file format has its own version; every reader refuses a newer one (exit 3)."""

import h5py
import pytest

from visemecap import file_kinds
from visemecap.errors import InputError
from visemecap.file_kinds import (
    ANALYSIS_FORMAT,
    ANALYSIS_FORMAT_VERSION,
    RAW_FORMAT,
    RAW_FORMAT_VERSION,
    file_format,
    open_visemecap_file,
)
from visemecap.rig.cli import main as rig_main
from visemecap.rig.session_file import RawSession, RawSessionWriter, SessionMetadata
from visemecap.toolkit.analysis_file import AnalysisFile, AnalysisMetadata

RAW_META = SessionMetadata("s", "f", 100.0, "", "1", True)
ANALYSIS_META = AnalysisMetadata("raw.h5", "s", "f", 100.0, True, "visemecap-default-1", "1")


def _raw(path, version=None):
    RawSessionWriter.create(path, RAW_META).close()
    if version is not None:
        with h5py.File(path, "r+") as f:
            f.attrs["format_version"] = version
    return path


def _analysis(path, version=None):
    AnalysisFile.create(path, ANALYSIS_META).close()
    if version is not None:
        with h5py.File(path, "r+") as f:
            f.attrs["format_version"] = version
    return path


def test_writers_stamp_their_own_format_version(tmp_path):
    with h5py.File(_raw(tmp_path / "r.h5"), "r") as f:
        assert (f.attrs["format"], f.attrs["format_version"]) == (RAW_FORMAT, RAW_FORMAT_VERSION)
    with h5py.File(_analysis(tmp_path / "a.h5"), "r") as f:
        assert (f.attrs["format"], f.attrs["format_version"]) == (
            ANALYSIS_FORMAT,
            ANALYSIS_FORMAT_VERSION,
        )
    with RawSession.open(tmp_path / "r.h5") as s:
        assert s.format_version == RAW_FORMAT_VERSION
    with AnalysisFile.open(tmp_path / "a.h5") as a:
        assert a.format_version == ANALYSIS_FORMAT_VERSION


def test_every_reader_refuses_a_newer_raw_session(tmp_path, capsys):
    newer = RAW_FORMAT_VERSION + 1
    path = _raw(tmp_path / "r.h5", newer)
    want = (
        rf"format_version {newer} is not supported.*reads {RAW_FORMAT} up to version "
        rf"{RAW_FORMAT_VERSION}.*upgrade visemecap"
    )
    with pytest.raises(InputError, match=want) as exc:
        RawSession.open(path)
    assert exc.value.exit_code == 3
    before = path.read_bytes()
    with pytest.raises(InputError, match=want):
        RawSessionWriter.resume(path)
    assert path.read_bytes() == before  # never opened for writing
    with pytest.raises(InputError, match=want):
        file_format(path)
    assert rig_main(["inspect", str(path)]) == 3
    assert "upgrade visemecap" in capsys.readouterr().err


def test_every_reader_refuses_a_newer_analysis_file(tmp_path, capsys):
    newer = ANALYSIS_FORMAT_VERSION + 1
    path = _analysis(tmp_path / "a.h5", newer)
    want = (
        rf"format_version {newer} is not supported.*reads {ANALYSIS_FORMAT} up to version "
        rf"{ANALYSIS_FORMAT_VERSION}.*upgrade visemecap"
    )
    before = path.read_bytes()
    for mode in ("r", "r+"):
        with pytest.raises(InputError, match=want) as exc:
            AnalysisFile.open(path, mode)
        assert exc.value.exit_code == 3
    with pytest.raises(InputError, match=want):  # not even replaced by a fresh file
        AnalysisFile.create(path, ANALYSIS_META, overwrite=True)
    assert path.read_bytes() == before
    assert rig_main(["inspect", str(path)]) == 3
    assert "upgrade visemecap" in capsys.readouterr().err


def test_the_two_versions_are_independent(tmp_path, monkeypatch):
    """A new analysis format version does not make a raw session of that version readable
    (and the other way round): each reader checks its own format's version only."""
    raw2 = _raw(tmp_path / "r.h5", 2)
    ana2 = _analysis(tmp_path / "a.h5", 2)
    monkeypatch.setattr(file_kinds, "ANALYSIS_FORMAT_VERSION", 2)
    open_visemecap_file(ana2, ANALYSIS_FORMAT).close()
    with pytest.raises(InputError, match="upgrade visemecap"):
        open_visemecap_file(raw2, RAW_FORMAT)
    monkeypatch.setattr(file_kinds, "ANALYSIS_FORMAT_VERSION", 1)
    monkeypatch.setattr(file_kinds, "RAW_FORMAT_VERSION", 2)
    open_visemecap_file(raw2, RAW_FORMAT).close()
    with pytest.raises(InputError, match="upgrade visemecap"):
        open_visemecap_file(ana2, ANALYSIS_FORMAT)


@pytest.mark.parametrize("version", [0, -1, None])
def test_a_version_no_visemecap_writes_is_not_blamed_on_an_old_visemecap(tmp_path, version):
    path = _raw(tmp_path / "r.h5")
    with h5py.File(path, "r+") as f:
        if version is None:
            del f.attrs["format_version"]
        else:
            f.attrs["format_version"] = version
    with pytest.raises(InputError, match="no visemecap writes") as exc:
        RawSession.open(path)
    assert "upgrade" not in str(exc.value)

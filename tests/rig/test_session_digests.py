"""The session writer's checksums (/digests): each take's rows, session-level data and a
resumed segment's rows are checksummed, the checksums match a CRC-32 computed here from the
file with h5py and zlib, and the reader refuses rows whose bytes changed (beats, sound, 2D)."""

import h5py
import numpy as np
import pytest

from tests.faults.bitrot import digest_rows, flip_byte, independent_digest, row_byte_offset
from visemecap.rig.session_file import RawSession, RawSessionWriter, SessionMetadata, TakeStart
from visemecap.rig.session_file.digests import DamagedDataError

META = SessionMetadata("s1", "spk", 100.0, "[rig]\nname = 'x'\n", "t", simulated=True)


def _take(w, k, rng, segment_base=0):
    t0 = (segment_base + k) * 10**9
    w.begin_take(TakeStart(f"T{segment_base + k}", "taNat", "aNa", 1, 100.0, "vcv", ("a",), t0))
    idx = np.arange(50) + 1000 * (segment_base + k)
    host = t0 + np.arange(50) * 10**6
    xy = rng.normal(size=(50, 2, 2)).astype(np.float32)
    images = rng.integers(0, 255, (50, 8, 16), dtype=np.uint8)
    w.append_frames("c", idx, host, idx, np.zeros(50, np.uint32), xy, np.zeros(50), images)
    w.append_beats([k, k + 1], [k, k + 1], [k, k + 1], [t0 + 10, t0 + 20])
    w.append_audio(k * 480, t0 + 5, rng.integers(-100, 100, (480, 1)))
    w.add_event(t0 + 3, "note", "ünïcode text")
    w.end_take(f"T{segment_base + k}", "complete", t0 + 49 * 10**6)


def _session(path, takes=2):
    rng = np.random.default_rng(1)
    with RawSessionWriter.create(path, META) as w:
        w.add_camera("c", "sim:x", 16, 8, 300.0, ["m0", "m1"], True)
        w.add_audio("mic", 48000, 1, "block")
        for k in range(takes):
            _take(w, k, rng)
    return path


def test_digests_match_an_independent_crc_and_a_resume_appends(tmp_path):
    path = _session(tmp_path / "s.h5")
    with RawSessionWriter.resume(path, rig_config_toml="[rig]\nname = 'y'\n") as w:
        w.add_camera("c", "sim:x", 16, 8, 300.0, ["m0", "m1"], True)
        w.add_audio("mic", 48000, 1, "block")
        _take(w, 0, np.random.default_rng(2), segment_base=10)
    rows = digest_rows(path)
    for ds, _take_id, a, b, alg, digest in rows:
        want = independent_digest(path, ds, a, b, alg)
        assert want is None or want == digest, (ds, a, b)
    by_take = {}
    for ds, take_id, a, b, *_ in rows:
        by_take.setdefault(take_id, {})[ds] = (a, b)
    # each take's rows of every table it added to, exactly: 50 frames, 2 beats, 480 samples
    assert by_take["T1"]["/cameras/c/frames/markers2d"] == (50, 100)
    assert by_take["T1"]["/cameras/c/images/image"] == (50, 100)
    assert by_take["T1"]["/beats"] == (2, 4)
    assert by_take["T1"]["/audio/samples/pcm"] == (480, 960)
    assert by_take["T1"]["/takes/ended"] == (1, 2)
    assert by_take["T10"]["/cameras/c/frames/markers2d"] == (100, 150)
    # session level: the config text, the root's and camera's attributes, both segments' rows
    assert {"/rig_config_toml", "/", "/cameras/c", "/audio"} <= set(by_take[""])
    with h5py.File(path) as f:
        seg = f["digests"]["segment"][:]
    assert set(seg.tolist()) == {0, 1}
    with RawSession.open(path) as s:
        report = s.verify_all()
    assert [t.status for t in report.takes] == ["ok", "ok", "ok"] and not report.any_damaged


@pytest.mark.parametrize(
    "dataset,row,read",
    [
        ("/beats", 2, lambda s: s.take_beats("T1")),
        ("/audio/samples/pcm", 700, lambda s: s.audio_samples(480, 960)),
        ("/cameras/c/frames/markers2d", 75, lambda s: s.take_frames("T1", "c")),
        ("/cameras/c/images/image", 60, lambda s: s.images("c", slice(50, 100))),
    ],
)
def test_the_reader_refuses_rows_whose_bytes_changed(tmp_path, dataset, row, read):
    path = _session(tmp_path / "s.h5")
    with RawSession.open(path) as s:
        good = read(s)
    flip_byte(path, row_byte_offset(path, dataset, row))
    with RawSession.open(path) as s:
        with pytest.raises(DamagedDataError, match=f"take T1: {dataset} rows"):
            read(s)
        s.take_frames("T0", "c")  # the other take reads
        s.take_beats("T0")
    with RawSession.open(path, verify=False) as s:  # what rig inspect --verify looks at
        bad = read(s)
        report = s.verify_all()
    assert type(bad) is type(good)
    assert [t.status for t in report.takes] == ["ok", "damaged"]
    assert report.takes[1].damaged[0][0] == dataset


def test_a_take_whose_checksums_did_not_reach_the_file_is_unverified(tmp_path):
    path = _session(tmp_path / "s.h5")
    with h5py.File(path, "r+") as f:  # as a crash inside the flush of T1's end could leave it
        d = f["digests"]
        keep = [i for i, t in enumerate(d["take_id"][:]) if t.decode() != "T1"]
        assert keep == list(range(len(keep)))
        d.resize((len(keep),))
    with RawSession.open(path) as s:
        assert [t.status for t in s.takes] == ["complete", "complete"]
        report = s.verify_all()
        s.take_frames("T1", "c")  # no checksum: read as before
    assert [t.status for t in report.takes] == ["ok", "unverified"]
    assert not report.any_damaged


def test_repair_withdraws_a_damaged_take_and_the_others_read_whole(tmp_path):
    from visemecap.rig.session_file import repair_session

    path = _session(tmp_path / "s.h5", takes=3)
    flip_byte(path, row_byte_offset(path, "/cameras/c/frames/markers2d", 75))
    with RawSession.open(path) as s:
        with pytest.raises(DamagedDataError, match="take T1"):
            s.frames("c")  # every frame: T1 is complete, so checked
    before = path.read_bytes()
    r = repair_session(path, tmp_path / "fixed.h5")
    assert path.read_bytes() == before
    assert (r.verified_takes, r.damaged_takes) == (("T0", "T2"), ("T1",))
    with RawSession.open(tmp_path / "fixed.h5") as s:
        assert [t.status for t in s.takes] == ["complete", "aborted", "complete"]
        assert s.take("T1").reason.startswith("withdrawn by rig repair: damaged on disk")
        assert len(s.frames("c").index) == 150  # the withdrawn take no longer stops a whole read
        with pytest.raises(DamagedDataError):
            s.take_frames("T1", "c")  # but its own rows are still refused
        s.take_frames("T2", "c")


def test_column_checksum_of_empty_and_big_endian_rows():
    """No rows of any shape is the CRC of no bytes; a big-endian column is checked over its
    little-endian bytes (the file's order), whatever order the caller's array has."""
    import zlib

    from visemecap.rig.session_file.digests import column_crc

    assert column_crc(np.zeros((0, 29, 2), np.float32), False) == zlib.crc32(b"") == 0
    assert column_crc(np.zeros((0, 29, 2), np.float32), False, 1234) == 1234
    big = np.arange(12, dtype=">f8").reshape(3, 4)
    assert column_crc(big, False) == zlib.crc32(big.astype("<f8").tobytes())

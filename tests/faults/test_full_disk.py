"""A full disk during a take (RLIMIT_FSIZE standing in for it): the rig stops with exit 1 and a
message, no traceback, and every take it logged as saved is readable with its frames, from
the file itself or from the copy `rig repair` writes. The original is never modified."""

from __future__ import annotations

import hashlib

import h5py
import numpy as np
import pytest

from tests.faults.rig_runs import file_size_limit, record, rig, write_config
from visemecap.errors import InputError
from visemecap.rig.session_file import RawSession, repair_session
from visemecap.rig.session_file.repair import stored_end_of_file

# (ring slots, every how many frames an image is stored, file-size limit in bytes): failures
# early in the first take, in the middle of the session and near its end. Unlimited, the
# 2-slot session is ~11.6 MB; the default ring (64 slots, 12.6 MB of shared memory, which the
# limit also bounds) needs a limit above its own size, so it stores every frame.
CASES = [
    (2, 2, 2_000_000),
    (2, 2, 5_000_000),
    (2, 2, 8_500_000),
    (None, 1, 14_000_000),
    (None, 1, 19_000_000),
]


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("ring_slots,store_every,limit", CASES)
def test_write_failure_keeps_every_saved_take(tmp_path, ring_slots, store_every, limit):
    cfg = write_config(tmp_path, ring_slots, store_every)
    out = tmp_path / "s.h5"
    run = record(cfg, out, "--items", "3", "--reps", "2", preexec_fn=file_size_limit(limit))
    assert run.tracebacks() == 0, run.stderr[-4000:]
    assert run.returncode == 1, run.stderr[-4000:]
    assert "event=writer-failed" in run.stderr and "EFBIG" in run.stderr
    assert f"rig record: writing {out} failed" in run.stderr
    saved = run.saved_takes()

    inspect = rig("inspect", str(out))
    assert "Traceback" not in inspect.stderr
    if inspect.returncode == 0:
        readable = out
    else:
        assert inspect.returncode == 3, inspect.stderr
        assert f"rig repair {out} --out" in inspect.stderr  # the reader says what to do
        assert "needs repair" in run.stderr and "rig repair" in run.stderr
        before = _sha(out)
        readable = tmp_path / "repaired.h5"
        fixed = rig("repair", str(out), "--out", str(readable))
        assert fixed.returncode == 0, fixed.stderr
        assert "Traceback" not in fixed.stderr
        assert _sha(out) == before  # the original is untouched
        assert rig("inspect", str(readable)).returncode == 0

    with RawSession.open(readable) as s:
        status = {t.take_id: t.status for t in s.takes}
        for take_id in saved:
            assert status[take_id] == "complete", (take_id, status)
            beats = s.take_beats(take_id)
            assert len(beats) == 4  # vcv_beats = 3: a take runs from beat to beat
            frames = s.take_frames(take_id, "left")
            assert len(frames) >= 5  # 30 fps x 0.3 s, a few may drop
            assert np.all(np.diff(frames.host_ns) > 0)
            assert np.isfinite(frames.markers2d).any()
        # nothing the rig did not save is reported complete
        assert {t for t, st in status.items() if st == "complete"} <= set(saved)


def _small_session(tmp_path):
    cfg = write_config(tmp_path, 2, 0)
    out = tmp_path / "ok.h5"
    run = record(cfg, out, "--items", "1", "--reps", "1")
    assert run.returncode == 0, run.stderr[-3000:]
    return out


def test_stored_end_of_file_of_an_intact_file_is_its_size(tmp_path):
    out = _small_session(tmp_path)
    assert stored_end_of_file(out) == out.stat().st_size
    with h5py.File(out, "r") as f:  # HDF5's own view of the end of the file
        assert f.id.get_filesize() == stored_end_of_file(out)


def test_repair_refuses_an_existing_output_itself_and_a_text_file(tmp_path):
    out = _small_session(tmp_path)
    before = _sha(out)
    with pytest.raises(InputError, match="is the file to repair"):
        repair_session(out, out)
    other = tmp_path / "taken.h5"
    other.write_bytes(b"keep")
    r = rig("repair", str(out), "--out", str(other))
    assert r.returncode == 3 and "already exists" in r.stderr
    assert other.read_bytes() == b"keep"
    text = tmp_path / "notes.txt"
    text.write_text("not hdf5\n")
    r = rig("repair", str(text), "--out", str(tmp_path / "x.h5"))
    assert r.returncode == 3 and "superblock" in r.stderr
    assert not (tmp_path / "x.h5").exists()
    assert _sha(out) == before
    # an intact file repairs to an identical copy
    copy = tmp_path / "copy.h5"
    report = repair_session(out, copy)
    assert report.repaired_bytes == report.original_bytes and _sha(copy) == before
    assert report.complete_takes == ("vcv-aBa-r01-a1",)


def test_a_ring_above_the_file_size_limit_stops_the_rig_with_a_message(tmp_path):
    # the default ring (64 slots of 512x384) is 12.6 MB of shared memory, which the limit
    # also bounds: the camera cannot run, the rig says why and exits 1 with the file readable
    cfg = write_config(tmp_path, None, 2)
    out = tmp_path / "s.h5"
    run = record(cfg, out, "--items", "1", "--reps", "1", preexec_fn=file_size_limit(2_000_000))
    assert run.tracebacks() == 0, run.stderr[-4000:]
    assert run.returncode == 1
    assert "above the file-size limit" in run.stderr and "ring_slots" in run.stderr
    with RawSession.open(out) as s:
        assert s.takes == []

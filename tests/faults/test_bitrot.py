"""Damaged bytes in a recorded session are reported, never read as good: a recorded session
verifies clean against a checksum computed here independently; one flipped byte in a finished
take's 2D rows, raw images or video file (in a copy) makes `rig inspect --verify` exit 3 naming
the dataset and take, and the readers (`rig export`, `toolkit retrack`) refuse the take with
exit 3; `rig repair` withdraws it; SIGKILL mid-take leaves every finished take verified and
the interrupted one unverified."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from tests.faults.bitrot import (
    copy_session,
    damage,
    digest_rows,
    independent_digest,
    take_rows,
    take_video_file,
    video_config,
)
from tests.faults.rig_runs import record, rig
from tests.rig.test_daemon_e2e import Rig


def toolkit(*args: str) -> subprocess.CompletedProcess:
    cmd = [
        sys.executable,
        "-c",
        "import sys; from visemecap.toolkit.cli import main; sys.exit(main())",
    ]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    d = tmp_path_factory.mktemp("bitrot")
    run = record(video_config(d), d / "s.h5", "--items", "3", "--reps", "1")
    assert run.returncode == 0, run.stderr[-3000:]
    assert len(run.saved_takes()) == 3, run.stderr[-3000:]
    return d / "s.h5", run.saved_takes()


def _verify(path):
    p = rig("inspect", "--verify", "--json", str(path))
    assert "Traceback" not in p.stderr, p.stderr
    return p.returncode, json.loads(p.stdout), p.stderr


def test_a_recorded_session_verifies_against_an_independent_checksum(session):
    path, saved = session
    code, report, _err = _verify(path)
    assert code == 0
    assert {t["take_id"]: t["status"] for t in report["takes"]} == dict.fromkeys(saved, "ok")
    assert report["session"]["status"] == "ok"
    rows = digest_rows(path)
    checked = 0
    for ds, _take, a, b, alg, digest in rows:
        want = independent_digest(path, ds, a, b, alg)
        if want is not None:
            assert want == digest, (ds, a, b)
            checked += 1
    assert checked >= 0.9 * len(rows)
    kinds = {alg for *_x, alg, _d in rows}
    assert kinds == {"crc32", "crc32-attrs", "crc32-file"}
    # every finished take's 2D rows and images lie in ranges checksummed for that take
    for take in saved:
        for table in ("cameras/left/frames", "cameras/left/images"):
            mine = take_rows(path, table, take)
            assert len(mine)
            ranges = [(a, b) for ds, t, a, b, *_ in rows if t == take and ds == f"/{table}/host_ns"]
            assert all(any(a <= r < b for a, b in ranges) for r in mine), (take, table)
        # and its video file has a checksum too
        video = take_video_file(path, take)
        rel = str(video.relative_to(path.parent))
        assert any(ds == rel and alg == "crc32-file" for ds, _t, _a, _b, alg, _d in rows)


@pytest.mark.parametrize("what", ["2d", "images", "video"])
def test_a_flipped_byte_is_reported_and_the_take_refused(session, tmp_path, what):
    src, saved = session
    path = copy_session(src, tmp_path / "copy")
    victim = saved[1]
    dataset = damage(path, what, victim)
    code, report, err = _verify(path)
    assert code == 3, report
    status = {t["take_id"]: t for t in report["takes"]}
    assert status[victim]["status"] == "damaged"
    assert any(d[0] == dataset for d in status[victim]["damaged"]), status[victim]
    assert all(status[t]["status"] == "ok" for t in saved if t != victim)
    text = rig("inspect", "--verify", str(path))
    assert text.returncode == 3 and f"take {victim}" in text.stdout and dataset in text.stdout
    # the readers refuse the take instead of reading its rows
    if what == "2d":
        p = rig("export", str(path), "--what", "markers2d", "--take", victim)
    elif what == "images":
        p = rig("view", str(path), "--take", victim, "--out", str(tmp_path / "v.webm"))
    else:
        p = toolkit("retrack", str(path), "--out", str(tmp_path / "r.csv"))
    assert p.returncode == 3, (p.returncode, p.stderr[-2000:])
    assert "Traceback" not in p.stderr
    assert "damaged data in take " + victim in p.stderr and dataset in p.stderr, p.stderr
    # the other takes still read
    if what == "2d":
        other = rig("export", str(path), "--what", "markers2d", "--take", saved[0])
        assert other.returncode == 0, other.stderr
    # rig repair keeps the intact takes and withdraws the damaged one
    before = path.read_bytes()
    fixed = rig("repair", str(path), "--out", str(tmp_path / "copy" / "fixed.h5"))
    assert fixed.returncode == 0, fixed.stderr
    assert path.read_bytes() == before
    assert f"1 damaged, withdrawn (end row marked aborted in the copy): {victim}" in fixed.stdout
    from visemecap.rig.session_file import RawSession

    with RawSession.open(tmp_path / "copy" / "fixed.h5") as s:
        assert {t.take_id: t.status for t in s.takes} == {
            t: ("aborted" if t == victim else "complete") for t in saved
        }
        assert "damaged on disk" in s.take(victim).reason


def test_files_without_checksums_read_and_verify_as_unverified(session, tmp_path):
    import h5py

    path = copy_session(session[0], tmp_path / "old")
    with h5py.File(path, "r+") as f:  # as a file from before checksums
        del f["digests"]
    code, report, _err = _verify(path)
    assert code == 0 and not report["has_checksums"]
    assert {t["status"] for t in report["takes"]} == {"unverified"}
    p = rig("export", str(path), "--what", "markers2d")
    assert p.returncode == 0 and p.stdout.count("\n") > 10


def test_sigkill_mid_take_leaves_finished_takes_verified(tmp_path):
    out = tmp_path / "s.h5"
    plan = ("--plan", "vcv", "--items", "3", "--reps", "2", "--no-prompt", "--no-console")
    r = Rig(video_config(tmp_path), out, *plan, speed=100)  # 1.8 s takes: the kill lands inside one
    r.wait_line(r"event=take-saved", count=2)
    r.wait_line(r"event=take-begin", count=3)  # the third take is being recorded
    # the line is logged before the writer thread stores the take's start row: a kill right
    # after it could find no begun take in the file (nothing lost, but nothing to check)
    time.sleep(0.5)
    os.kill(r.proc.pid, signal.SIGKILL)
    r.wait()
    saved = [ln.split("take_id=")[1].split()[0] for ln in r.lines if "event=take-saved" in ln]
    code, report, _err = _verify(out)
    assert code == 0, report
    status = {t["take_id"]: (t["take_status"], t["status"]) for t in report["takes"]}
    for take in saved:
        assert status[take] == ("complete", "ok"), status
    cut = [k for k, (st, _v) in status.items() if st == "incomplete"]
    assert cut and all(status[k][1] == "unverified" for k in cut), status

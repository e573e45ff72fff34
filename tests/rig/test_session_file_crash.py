"""Raw session writer killed with SIGKILL: finished takes stay readable, the rest are incomplete."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from visemecap.rig.cli import main as rig_main
from visemecap.rig.session_file import RawSession

N_MARKERS = 30
FRAMES_PER_TAKE = 300
PERIOD_NS = 3_333_333
BASE = 10_000_000  # first frame index of a resumed run

# The child is a real writer process: two cameras, 30 markers, 10-frame batches (as the rig
# appends them), one take after another, printing each take id once end_take has returned.
CHILD = textwrap.dedent(f"""
    import sys, time
    import numpy as np
    from visemecap.rig.session_file import RawSessionWriter, SessionMetadata, TakeStart
    BASE = {BASE}
    path, mode = sys.argv[1], sys.argv[2]
    prefix, i = ("R", BASE) if mode == "resume" else ("T", 0)
    if mode == "resume":
        w = RawSessionWriter.resume(path, fsync=False)
    else:
        w = RawSessionWriter.create(path, SessionMetadata("crash", "female", 100.0, "", "t", True),
                                    fsync=False)
    for cam in ("cam0", "cam1"):
        w.add_camera(cam, "sim:" + cam, 512, 384, 300.0, [f"m{{i}}" for i in range({N_MARKERS})], False)
    def frames(i0, n, cam):
        idx = np.arange(i0, i0 + n)
        xy = idx[:, None, None] * 0.5 + np.arange({N_MARKERS})[None, :, None] + [0.0, 0.25]
        return dict(index=idx, host_ns=idx * {PERIOD_NS}, sequence=idx,
                    flags=np.zeros(n, np.uint32), markers2d=xy + (cam == "cam1"),
                    led=np.zeros(n, np.float32))
    for k in range(100000):
        tid = f"{{prefix}}{{k:04d}}"
        w.begin_take(TakeStart(tid, "taNat", "aNa", k, 100.0, "vcv", ("D", "a", "N", "a", "D"),
                               i * {PERIOD_NS}))
        per_take = 10**9 if mode == "slow" else {FRAMES_PER_TAKE}
        for b in range(0, per_take, 10):
            for cam in ("cam0", "cam1"):
                w.append_frames(cam, **frames(i + b, 10, cam))
            if mode == "slow":
                time.sleep(0.01)
                if (b // 10) % 50 == 0:
                    print("appended", b + 10, flush=True)
        w.append_beats([2 * k, 2 * k + 1], [k, k + 1], [k, k + 1], [i * {PERIOD_NS} + 1, i * {PERIOD_NS} + 2])
        w.end_take(tid, "complete", (i + per_take - 1) * {PERIOD_NS})
        i += per_take
        print(tid, flush=True)
""")


def _expected(i0, n, cam):
    idx = np.arange(i0, i0 + n)
    xy = idx[:, None, None] * 0.5 + np.arange(N_MARKERS)[None, :, None] + [0.0, 0.25]
    return idx, (xy + (cam == "cam1")).astype(np.float32)


def _run_child(path, mode):
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), mode], stdout=subprocess.PIPE, text=True, env=env
    )


def _kill_after(path, mode, n_takes, delay_s):
    """Run a writer until it has ended ``n_takes`` takes, wait ``delay_s``, SIGKILL it; the
    ids of every take whose end_take returned (including those printed after our read)."""
    child = _run_child(path, mode)
    printed = [child.stdout.readline().strip() for _ in range(n_takes)]
    time.sleep(delay_s)
    child.send_signal(signal.SIGKILL)
    child.wait(10)
    return printed + [line.strip() for line in child.stdout]


@pytest.mark.parametrize("n_takes,delay_s", [(3, 0.0), (6, 0.013), (10, 0.031)])
def test_sigkill_mid_corpus_leaves_finished_takes_readable(tmp_path, capsys, n_takes, delay_s):
    path = tmp_path / "crash.h5"
    printed = _kill_after(path, "takes", n_takes, delay_s)  # kills at varied points of a take
    assert all(p.startswith("T") for p in printed), printed

    with RawSession.open(path) as s:
        status = {t.take_id: t.status for t in s.takes}
        for tid in printed:  # every take whose end_take returned is complete and intact
            assert status[tid] == "complete", (tid, status)
            k = int(tid[1:])
            for cam in ("cam0", "cam1"):
                ft = s.take_frames(tid, cam)
                idx, xy = _expected(k * FRAMES_PER_TAKE, FRAMES_PER_TAKE, cam)
                np.testing.assert_array_equal(ft.index, idx)
                np.testing.assert_array_equal(ft.markers2d, xy)
            assert len(s.take_beats(tid)) == 2
        rest = [t for t in s.takes if t.take_id not in printed]
        # at most one take ended after our last read, and the one being recorded is incomplete
        assert [t.status for t in rest] in (
            ["incomplete"],
            ["complete", "incomplete"],
            [],
            ["complete"],
        )
        n_incomplete = s.status_counts()["incomplete"]

    assert rig_main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"{n_incomplete} incomplete" in out
    if n_incomplete:
        assert f"incomplete  {rest[-1].take_id}" in out


def test_sigkill_mid_take_keeps_the_data_of_its_last_flush(tmp_path):
    """A take that never ends keeps what was appended up to about a second before the kill."""
    path = tmp_path / "crash.h5"
    child = _run_child(path, "slow")
    appended = 0
    while appended < 1500:  # ~1.5 s of appending at ~1000 frames/s per camera
        appended = int(child.stdout.readline().split()[1])
    child.send_signal(signal.SIGKILL)
    child.wait(10)
    with RawSession.open(path) as s:
        (take,) = s.takes
        assert take.status == "incomplete"
        for cam in ("cam0", "cam1"):
            ft = s.take_frames(take.take_id, cam)
            # flushed at least once a second: no more than ~1.2 s of appending lost
            assert appended - 1200 <= len(ft) <= appended + 600, (appended, len(ft))
            idx, xy = _expected(0, len(ft), cam)
            np.testing.assert_array_equal(ft.index, idx)
            np.testing.assert_array_equal(ft.markers2d, xy)


def test_sigkill_of_a_resumed_writer_keeps_both_segments(tmp_path):
    """Crash, resume the crashed file, crash again: every finished take of both runs is intact."""
    path = tmp_path / "crash.h5"
    first = _kill_after(path, "takes", 4, 0.01)
    second = _kill_after(path, "resume", 3, 0.02)
    with RawSession.open(path) as s:
        status = {t.take_id: t.status for t in s.takes}
        assert [g.mode for g in s.segments()] == ["create", "resume"]
        for tid, base in [(t, 0) for t in first] + [(t, BASE) for t in second]:
            assert status[tid] == "complete", (tid, status)
            k = int(tid[1:])
            for cam in ("cam0", "cam1"):
                ft = s.take_frames(tid, cam)
                idx, xy = _expected(base + k * FRAMES_PER_TAKE, FRAMES_PER_TAKE, cam)
                np.testing.assert_array_equal(ft.index, idx)
                np.testing.assert_array_equal(ft.markers2d, xy)
        others = [t.status for t in s.takes if t.take_id not in first + second]
        assert others.count("incomplete") <= 2 and set(others) <= {"complete", "incomplete"}


class _Column:
    """A column of a fake column table whose row ``lost`` raises like a string whose heap
    object a crash never wrote."""

    def __init__(self, values, lost):
        self.values, self.lost = np.asarray(values), lost
        self.shape = self.values.shape

    def __getitem__(self, rows):
        if self.lost in range(*rows.indices(len(self.values))):
            raise OSError("Can't synchronously read data (bad heap pointer)")
        return self.values[rows]


@pytest.mark.parametrize("fill_after", [0, 3])
def test_rows_whose_strings_were_lost_are_cut_with_the_fill_after_them(fill_after):
    """6 finished rows, one row whose string never reached the file, then fill rows (the
    order a SIGKILL can leave): the table holds the 6 finished rows."""
    from visemecap.rig.session_file.tables import HOST_NS_FILL, valid_rows

    host_ns = [1, 2, 3, 4, 5, 6, 7] + [HOST_NS_FILL] * fill_after
    node = {"host_ns": _Column(host_ns, lost=99), "name": _Column(["x"] * len(host_ns), lost=6)}
    assert valid_rows(node, {"host_ns": None, "name": None}) == 6

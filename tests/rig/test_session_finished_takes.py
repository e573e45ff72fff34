"""Takes written whole (``RawSessionWriter.write_finished_takes``, the simulator's path) give
the file ``begin_take`` + ``end_take`` of each give: every group, dataset (values, dtype,
shape, chunks), attribute and checksum row equal, walked with h5py; the readers and ``rig
inspect --verify`` accept it; and a writer killed inside the batch leaves a file that reads
as the takes finished before it."""

import json
import os
import subprocess
import sys
import textwrap
import time
import types

import h5py
import numpy as np
import pytest

from tests.faults.bitrot import digest_rows, independent_digest
from visemecap.rig.cli import main as rig_main
from visemecap.rig.session_file import (
    FinishedTake,
    RawSession,
    RawSessionWriter,
    SessionMetadata,
    TakeBeats,
    TakeStart,
)
from visemecap.rig.session_file import writer as writer_module
from visemecap.rig.session_file.digests import column_crc, range_crcs
from visemecap.simulators.corpus import simulate_session
from visemecap.toolkit.simulated_session import write_raw_session, write_session

META = SessionMetadata("s1", "spk", 100.0, "[rig]\nname = 'x'\n", "t", simulated=True)


@pytest.fixture
def fixed_clock(monkeypatch):
    """The wall clock and CLOCK_MONOTONIC the writer stores (segment opening, take begin and
    end times) held still, so two files written at different moments can be equal."""
    monkeypatch.setattr(writer_module, "_now_utc", lambda: "2026-01-02T03:04:05+00:00")
    monkeypatch.setattr(
        writer_module,
        "time",
        types.SimpleNamespace(monotonic=time.monotonic, monotonic_ns=lambda: 123_456_789),
    )


@pytest.mark.parametrize(
    "data,text",
    [
        (np.arange(60, dtype=">i4").reshape(10, 3, 2), False),  # big-endian, N-D rows
        (np.linspace(0, 1, 10), False),
        (np.array(["", "a", "ünï", "tab\tx", "b" * 300] * 2, dtype=object), True),
        (np.array([b"raw", b""] * 5, dtype=object), True),
    ],
)
def test_range_checksums_equal_one_checksum_per_range(data, text):
    edges = [0, 0, 3, 3, 4, 9, 10]
    got = range_crcs(data, text, edges, crc=12345)
    # an empty range: the CRC it continues from (12345 for the first, else 0)
    want = [
        column_crc(data[a:b], text, 0 if i else 12345) if b > a else (0 if i else 12345)
        for i, (a, b) in enumerate(zip(edges, edges[1:]))
    ]
    assert got == want


def _write_live(w, takes):
    """The rig's path: each take begun, then ended."""
    for t in takes:
        w.begin_take(t.start)
        w.end_take(t.start.take_id, t.status, t.end_ns, t.reason, t.clock_bound_ns, t.beats)


def _assert_same_file(a, b):
    """Every object of two HDF5 files equal: groups and their attributes, datasets' dtype,
    shape, chunks, maxshape, fill value, values (field by field) and attributes."""
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        names = []
        fa.visit(names.append)
        other = []
        fb.visit(other.append)
        assert names == other
        for name in ["/", *names]:
            x, y = fa[name], fb[name]
            assert type(x) is type(y), name
            assert sorted(x.attrs) == sorted(y.attrs), name
            for k in x.attrs:
                np.testing.assert_array_equal(x.attrs[k], y.attrs[k], err_msg=f"{name} @{k}")
            if not isinstance(x, h5py.Dataset):
                continue
            assert (x.dtype, x.shape, x.chunks, x.maxshape) == (
                y.dtype,
                y.shape,
                y.chunks,
                y.maxshape,
            )
            np.testing.assert_array_equal(x.fillvalue, y.fillvalue, err_msg=name)
            vx, vy = x[()], y[()]
            for field in x.dtype.names or (None,):
                fx = vx if field is None else vx[field]
                fy = vy if field is None else vy[field]
                np.testing.assert_array_equal(fx, fy, err_msg=f"{name} {field}")


def _verified(path):
    with RawSession.open(path) as s:
        report = s.verify_all()
        statuses = [t.status for t in s.takes]
    assert not report.any_damaged and report.session.status == "ok"
    return statuses, [t.status for t in report.takes]


def test_a_simulated_session_written_whole_equals_the_take_by_take_file(
    tmp_path, fixed_clock, capsys
):
    session = simulate_session("female", 100, seed=3, items=4, reps=2)
    assert {t.kind for t in session.takes} == {"static", "vcv", "word"}
    raw, _analysis = write_session(session, tmp_path / "whole")

    old = tmp_path / "per-take.h5"
    write_raw_session(session, old, take_by_take=True)  # the rig's begin_take + end_take
    _assert_same_file(old, raw)

    statuses, checks = _verified(raw)
    assert statuses == ["complete"] * len(session.takes)
    assert checks == ["ok"] * len(session.takes)
    # the checksums hold against a CRC-32 computed here from the file alone
    rows = digest_rows(raw)
    assert len({r[1] for r in rows if r[1]}) == len(session.takes)
    for ds, _take, a, b, alg, digest in rows:
        want = independent_digest(raw, ds, a, b, alg)
        assert want is None or want == digest, (ds, a, b)
    with RawSession.open(raw) as s:
        first = session.takes[0]
        assert s.take_beats(first.take_id).index.size > 0
        assert s.take(first.take_id).end_ns == session.host_ns(first.end_s)
    assert rig_main(["inspect", "--verify", "--json", str(raw)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert {t["status"] for t in report["takes"]} == {"ok"}


def _takes(prefix, n, t0=0, supersede=None):
    """Takes with every optional part: aborted ones with reasons, clock bounds and beat numbers
    on some only, a redo superseding an earlier take."""
    out = []
    for k in range(n):
        start = TakeStart(
            f"{prefix}{k}",
            "taNat",
            "aNa",
            k + 1,
            100.0,
            ("vcv", "static", "word")[k % 3],
            ("D", "a", "N", "a", "D"),
            t0 + k * 10**9,
            supersede if k == 1 else None,
        )
        out.append(
            FinishedTake(
                start,
                "aborted" if k % 4 == 3 else "complete",
                t0 + k * 10**9 + 5 * 10**8,
                "operator said redo ü" if k % 4 == 3 else "",
                clock_bound_ns=None if k % 3 == 2 else 1e3 * (k + 1),
                beats=TakeBeats(2 * k, 2 * k + 6, (2 * k + 3,) if k % 2 else (), k % 3)
                if k % 5
                else None,
            )
        )
    return out


def _session_ops(path, batch, mode="create"):
    """One session, batch or take by take: rows pending before the takes (beats, frames, an
    event), a live take, then takes written whole (or live), then a resumed segment."""
    rng = np.random.default_rng(5)
    with RawSessionWriter.create(path, META) as w:
        w.add_camera("c", "sim:x", 16, 8, 300.0, ["m0", "m1"], False)
        w.add_audio("mic", 48000, 1, "block")
        idx = np.arange(20)
        w.append_frames(
            "c",
            idx,
            idx * 10**6,
            idx,
            np.zeros(20, np.uint32),
            rng.normal(size=(20, 2, 2)),
            np.zeros(20),
        )
        w.append_beats([0, 1], [5, 6], [5, 6], [10, 20])
        w.add_event(30, "note", "before the takes")
        _write_live(w, _takes("L", 1))
        w.append_audio(0, 40, rng.integers(-100, 100, (480, 1)))
        takes = _takes("B", 7, t0=10**10, supersede="B0")
        if batch:
            w.write_finished_takes(takes)
        else:
            _write_live(w, takes)
        w.append_beats([2], [7], [7], [10**12])  # after the takes: checksummed at close
    with RawSessionWriter.resume(path) as w:
        takes = _takes("R", 3, t0=10**11, supersede="B2")
        if batch:
            w.write_finished_takes(takes)
        else:
            _write_live(w, takes)


def test_every_optional_part_and_a_resumed_segment_are_written_as_take_by_take(
    tmp_path, fixed_clock
):
    _session_ops(tmp_path / "live.h5", batch=False)
    _session_ops(tmp_path / "whole.h5", batch=True)
    _assert_same_file(tmp_path / "live.h5", tmp_path / "whole.h5")
    statuses, checks = _verified(tmp_path / "whole.h5")
    assert statuses.count("aborted") == 1 and statuses.count("superseded") == 2
    assert checks == ["ok"] * 11
    with RawSession.open(tmp_path / "whole.h5") as s:
        t = s.take("B3")
        assert (t.status, t.reason, t.clock_bound_ns) == ("aborted", "operator said redo ü", 4e3)
        assert s.take("B1").beats == TakeBeats(2, 8, (5,), 1)
        assert s.take("B0").superseded_by == "B1"


def test_takes_that_cannot_be_written_are_refused_before_anything_is(tmp_path):
    path = tmp_path / "s.h5"
    with RawSessionWriter.create(path, META) as w:
        good = _takes("T", 2)
        w.write_finished_takes(good)
        for bad, why in [
            (_takes("T", 1), "already exists"),  # an id the file has
            (_takes("U", 2) + _takes("U", 1), "already exists"),  # twice in the batch
            (_takes("V", 2, supersede="nope"), "supersedes unknown take"),
            (
                [FinishedTake(TakeStart("W", "p", "i", 1, 1.0, "vcv", ("a",), 0), "done", 1)],
                "status",
            ),
        ]:
            with pytest.raises(ValueError, match=why):
                w.write_finished_takes(bad)
        w.begin_take(TakeStart("X", "p", "i", 1, 1.0, "vcv", ("a",), 0))
        with pytest.raises(ValueError, match="still open"):
            w.write_finished_takes(_takes("Y", 1))
        w.end_take("X", "complete", 1)
        w.write_finished_takes([])
    with RawSession.open(path) as s:
        assert [t.take_id for t in s.takes] == ["T0", "T1", "X"]


# A writer that writes takes whole and dies (os._exit, as SIGKILL: no close, no atexit) just
# before or just after the n-th flush of its second batch.
CHILD = textwrap.dedent("""
    import os, sys
    from tests.rig.test_session_finished_takes import META, _takes
    from visemecap.rig.session_file import RawSessionWriter
    path, when, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    w = RawSessionWriter.create(path, META)
    w.write_finished_takes(_takes("A", 5))
    real, calls = RawSessionWriter.flush, [0]
    def flush(self):
        calls[0] += 1
        if (when, calls[0]) == ("before", n):
            os._exit(9)  # the rows of this flush are written to HDF5, not flushed
        real(self)
        if (when, calls[0]) == ("after", n):
            os._exit(9)
    RawSessionWriter.flush = flush
    w.write_finished_takes(_takes("B", 300, t0=10**12))
    os._exit(0)
""")


@pytest.mark.parametrize(
    "when,n,batch",
    [("before", 1, None), ("after", 1, "begun"), ("before", 2, "begun"), ("after", 2, "ended")],
)
def test_a_writer_killed_inside_a_batch_leaves_the_takes_finished_before(tmp_path, when, n, batch):
    path = tmp_path / "s.h5"
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    cmd = [sys.executable, "-c", CHILD, str(path), when, str(n)]
    assert subprocess.run(cmd, env=env, timeout=120).returncode == 9
    with RawSession.open(path) as s:
        takes = {t.take_id: t.status for t in s.takes}
        checks = {t.take_id: t.status for t in s.verify_all().takes}
        assert s.take_beats("A1").index.size == 0
    first = {f"A{k}": ("aborted" if k == 3 else "complete") for k in range(5)}
    assert {k: v for k, v in takes.items() if k.startswith("A")} == first
    assert all(checks[k] == "ok" for k in first)
    rest = {k: v for k, v in takes.items() if k.startswith("B")}
    if batch is None:  # killed before the batch's first flush: as if it never began
        assert rest == {}
    elif batch == "begun":  # start rows flushed, end rows not: incomplete, no checksums
        assert len(rest) == 300 and set(rest.values()) == {"incomplete"}
        assert {checks[k] for k in rest} == {"unverified"}
    else:
        assert len(rest) == 300 and "incomplete" not in rest.values()
        assert {checks[k] for k in rest} == {"ok"}

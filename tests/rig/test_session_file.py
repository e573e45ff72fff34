"""Raw session file: every record type round-trips; statuses, windows, segments and resume."""

import h5py
import numpy as np
import pytest

from visemecap.errors import InputError
from visemecap.rig.session_file import (
    RAW_FORMAT,
    RawSession,
    RawSessionWriter,
    SessionMetadata,
    TakeStart,
)

MARKERS = [f"m{i}" for i in range(5)]
PERIOD_NS = 3_333_333  # 300 fps


def _meta(**kw):
    base = dict(
        session_id="S01",
        speaker="female",
        speed_spm=100.0,
        rig_config_toml='[rig]\nname = "sim"\n' + "# pad\n" * 20000,  # > 64 kB attr limit
        software_version="9.9.9",
        simulated=True,
        created_utc="2026-12-13T08:00:00+00:00",
        notes="round trip",
    )
    base.update(kw)
    return SessionMetadata(**base)


def _frames(start_index, n, t0_ns, n_markers=len(MARKERS)):
    """Deterministic frames: marker m of frame i at (i + m/10, 2i + m)."""
    index = np.arange(start_index, start_index + n, dtype=np.int64)
    host = t0_ns + index * PERIOD_NS
    m = np.arange(n_markers)
    xy = np.stack([index[:, None] + m / 10, 2.0 * index[:, None] + m], axis=-1).astype(np.float32)
    xy[index % 7 == 0, 2] = np.nan  # marker 2 not seen in every 7th frame
    return dict(
        index=index,
        host_ns=host,
        sequence=index + 1000,
        flags=(index % 4).astype(np.uint32),
        markers2d=xy,
        led=(index % 100 == 0).astype(np.float32) * 200,
    )


def _take(tid, start_ns, supersedes=None, item="aNa", rep=1):
    return TakeStart(
        take_id=tid,
        prompt=f"t{item}t",
        item=item,
        repetition=rep,
        speed_spm=100.0,
        kind="vcv",
        sequence=("D", "a", "N", "a", "D"),
        start_ns=start_ns,
        supersedes=supersedes,
    )


def test_every_record_type_round_trips(tmp_path):
    path = tmp_path / "s.h5"
    rng = np.random.default_rng(1)
    images = rng.integers(0, 256, (60, 24, 32), dtype=np.uint8)
    with RawSessionWriter.create(path, _meta()) as w:
        w.add_camera("cam0", "sim:front", 32, 24, 300.0, MARKERS, store_frames=True)
        w.add_camera("cam1", "v4l2:/dev/video2", 512, 384, 300.0, MARKERS, store_frames=False)
        w.begin_take(_take("T1", 0))
        for k in range(0, 600, 30):  # small batches, as the rig appends them
            f0 = _frames(k, 30, 0)
            w.append_frames("cam0", **f0, images=images[k : k + 30] if k < 60 else None)
            w.append_frames("cam1", **_frames(k, 30, 1_000))
        w.add_drop(
            "cam1",
            after_index=99,
            host_ns=100 * PERIOD_NS,
            count=3,
            reason="gap in driver timestamps",
        )
        w.append_beats(
            [0, 1],
            np.array([4294967000, 295], np.uint32),
            [4294967000, 4294967591],
            [10, 600_000_010],
        )
        w.append_sync_samples([1, 2, 3], [11, 12, 13], [100, 200, 300])
        w.add_event(5, "camera-stall", "cam1 no frame for 0.5 s")
        w.set_sync_offsets("cam0", 1.5e6, 2.0e5)
        w.set_sync_offsets("cam0", 1.2e6, 1.0e5)
        w.end_take("T1", "complete", 599 * PERIOD_NS)
        w.begin_take(
            TakeStart(
                "T2", "taBat", "aBa", 3, 100.0, "vcv", ("D", "a", "B", "a", "D"), 700 * PERIOD_NS
            )
        )
        w.end_take("T2", "aborted", 800 * PERIOD_NS, reason="camera cam1 disconnected")
        w.begin_take(_take("T3", 900 * PERIOD_NS, supersedes="T2", item="aBa", rep=3))
        w.end_take("T3", "complete", 1000 * PERIOD_NS)
        w.begin_take(
            TakeStart(
                "W1",
                "JiBeKiRoNa",
                "JiBeKiRoNa",
                1,
                100.0,
                "word",
                tuple("J i B e K i R o N a".split()),
                1100 * PERIOD_NS,
            )
        )
        # W1 never ends: incomplete

    with RawSession.open(path) as s:
        m = s.metadata
        assert (m.session_id, m.speaker, m.speed_spm, m.simulated, m.notes) == (
            "S01",
            "female",
            100.0,
            True,
            "round trip",
        )
        assert m.rig_config_toml == _meta().rig_config_toml
        assert m.software_version == "9.9.9" and m.created_utc == "2026-12-13T08:00:00+00:00"
        assert s.format_version == 1
        assert [(t.take_id, t.status) for t in s.takes] == [
            ("T1", "complete"),
            ("T2", "superseded"),
            ("T3", "complete"),
            ("W1", "incomplete"),
        ]
        t2 = s.take("T2")
        assert (t2.recorded_status, t2.reason, t2.superseded_by) == (
            "aborted",
            "camera cam1 disconnected",
            "T3",
        )
        assert (t2.item, t2.repetition, t2.prompt, t2.sequence) == (
            "aBa",
            3,
            "taBat",
            ("D", "a", "B", "a", "D"),
        )
        assert s.take("T3").supersedes == "T2"
        w1 = s.take("W1")
        assert w1.end_ns is None and w1.duration_s is None and w1.sequence[-1] == "a"
        assert s.take("T1").duration_s == pytest.approx(599 * PERIOD_NS * 1e-9)
        assert s.status_counts() == {"complete": 2, "aborted": 0, "superseded": 1, "incomplete": 1}

        c0, c1 = s.cameras["cam0"], s.cameras["cam1"]
        assert (c0.uri, c0.width, c0.height, c0.nominal_fps, c0.marker_names, c0.store_frames) == (
            "sim:front",
            32,
            24,
            300.0,
            tuple(MARKERS),
            True,
        )
        assert (c0.n_frames, c0.n_images, c1.n_images, c1.store_frames) == (600, 60, 0, False)
        assert (c0.latency_ns, c0.spread_ns) == (1.2e6, 1.0e5)
        assert (c1.n_drops, c1.dropped_frames, c1.latency_ns) == (1, 3, None)

        ft = s.frames("cam1")
        want = _frames(0, 600, 1_000)
        for key, value in want.items():
            np.testing.assert_array_equal(getattr(ft, key), value, err_msg=key)
        assert ft.markers2d.dtype == np.float32 and ft.flags.dtype == np.uint32
        img = s.images("cam0", slice(5, 25))
        np.testing.assert_array_equal(img.images, images[5:25])
        np.testing.assert_array_equal(img.index, np.arange(5, 25))
        d = s.drops("cam1")
        assert (list(d.after_index), list(d.count), d.reason) == (
            [99],
            [3],
            ["gap in driver timestamps"],
        )
        b = s.beats()
        assert b.device_us.dtype == np.uint32 and list(b.device_us) == [4294967000, 295]
        assert list(b.device_us_unwrapped) == [4294967000, 4294967591]
        assert list(b.host_ns) == [10, 600_000_010] and list(b.index) == [0, 1]
        ss = s.sync_samples()
        assert (list(ss.host_send_ns), list(ss.host_recv_ns), list(ss.device_us_unwrapped)) == (
            [1, 2, 3],
            [11, 12, 13],
            [100, 200, 300],
        )
        ev = s.events()
        assert (ev.kind, ev.message, list(ev.host_ns)) == (
            ["camera-stall"],
            ["cam1 no frame for 0.5 s"],
            [5],
        )
        assert [sg.mode for sg in s.segments()] == ["create"]
        checks = s.sync_checks("cam0")
        assert list(checks["latency_ns"]) == [1.5e6, 1.2e6]
        with pytest.raises(InputError, match="without raw frames"):
            s.images("cam1")
        with pytest.raises(InputError, match="no camera 'cam9'"):
            s.frames("cam9")
        with pytest.raises(InputError, match="no take"):
            s.take("nope")
    with h5py.File(path, "r") as f:  # the documented root attributes, default file format
        assert f.attrs["format"] == RAW_FORMAT and f.attrs["format_version"] == 1
        assert f.libver[0] == "earliest"


def test_take_frames_are_those_within_start_and_end_inclusive(tmp_path):
    path = tmp_path / "s.h5"
    with RawSessionWriter.create(path, _meta()) as w:
        w.add_camera("cam0", "sim:x", 32, 24, 300.0, MARKERS, False)
        w.append_frames("cam0", **_frames(0, 1000, 0))
        w.begin_take(_take("A", 100 * PERIOD_NS))
        w.end_take("A", "complete", 199 * PERIOD_NS)
        w.begin_take(_take("B", 300 * PERIOD_NS + 1))  # starts just after frame 300
        w.append_beats(
            [0, 1, 2], [1, 2, 3], [1, 2, 3], [150 * PERIOD_NS, 250 * PERIOD_NS, 350 * PERIOD_NS]
        )
    with RawSession.open(path) as s:
        a = s.take_frames("A", "cam0")
        assert (a.index[0], a.index[-1], len(a)) == (100, 199, 100)
        b = s.take_frames("B", "cam0")  # incomplete: until the end of the data
        assert (b.index[0], b.index[-1]) == (301, 999)
        assert list(s.take_beats("A").index) == [0]
        assert list(s.frames("cam0", 5 * PERIOD_NS, 7 * PERIOD_NS).index) == [5, 6, 7]


def test_create_refuses_to_overwrite_an_existing_file(tmp_path):
    path = tmp_path / "s.h5"
    path.write_bytes(b"precious")
    with pytest.raises(InputError, match="already exists"):
        RawSessionWriter.create(path, _meta())
    assert path.read_bytes() == b"precious"


def test_writer_rejects_inconsistent_calls(tmp_path):
    with RawSessionWriter.create(tmp_path / "s.h5", _meta()) as w:
        w.add_camera("cam0", "sim:x", 32, 24, 300.0, MARKERS, False)
        f = _frames(0, 10, 0)
        with pytest.raises(ValueError, match="not added"):
            w.append_frames("camX", **f)
        bad = dict(f, led=np.zeros(9, np.float32))
        with pytest.raises(ValueError, match="rows"):
            w.append_frames("cam0", **bad)
        with pytest.raises(ValueError, match="store_frames=False"):
            w.append_frames("cam0", **f, images=np.zeros((10, 24, 32), np.uint8))
        w.begin_take(_take("A", 0))
        with pytest.raises(ValueError, match="still open"):
            w.begin_take(_take("B", 1))
        with pytest.raises(ValueError, match="complete' or 'aborted"):
            w.end_take("A", "superseded", 5)
        w.end_take("A", "complete", 5)
        with pytest.raises(ValueError, match="already exists"):
            w.begin_take(_take("A", 10))
        with pytest.raises(ValueError, match="unknown take"):
            w.begin_take(_take("B", 10, supersedes="Z"))
        with pytest.raises(ValueError, match="valid name"):
            w.begin_take(_take("a/b", 10))


def test_resume_appends_a_new_segment_without_touching_existing_takes(tmp_path):
    path = tmp_path / "s.h5"
    t_boot2 = 50 * PERIOD_NS  # after a reboot the monotonic clock restarts: times overlap
    with RawSessionWriter.create(path, _meta()) as w:
        w.add_camera("cam0", "sim:x", 32, 24, 300.0, MARKERS, False)
        w.begin_take(_take("A", 0))
        w.append_frames("cam0", **_frames(0, 200, 0))
        w.append_beats([0], [7], [7], [10 * PERIOD_NS])
        w.end_take("A", "complete", 199 * PERIOD_NS)
        w.begin_take(_take("B", 300 * PERIOD_NS))
        w.append_frames("cam0", **_frames(300, 20, 0))
        # B is left open: the rig crashed or was closed mid-take
    with h5py.File(path, "r") as f:
        before = {k: f[f"cameras/cam0/frames/{k}"][:] for k in ("index", "host_ns", "markers2d")}
        takes_before = f["takes/started"][:]
    with RawSession.open(path) as s:
        takes_before_status = [(t.take_id, t.status) for t in s.takes]
    assert takes_before_status == [("A", "complete"), ("B", "incomplete")]

    with RawSessionWriter.resume(path) as w:
        assert w.segment == 1
        w.add_camera("cam0", "sim:x", 32, 24, 300.0, MARKERS, False)  # same camera: accepted
        with pytest.raises(InputError, match="cannot change"):
            w.add_camera("cam0", "sim:x", 64, 24, 300.0, MARKERS, False)
        w.begin_take(_take("A2", t_boot2, supersedes="A"))
        w.append_frames("cam0", **_frames(0, 100, t_boot2))  # source restarted at frame 0
        w.append_beats([0], [9], [9], [t_boot2 + 5])
        w.end_take("A2", "complete", t_boot2 + 99 * PERIOD_NS)

    with h5py.File(path, "r") as f:
        for k, v in before.items():
            np.testing.assert_array_equal(f[f"cameras/cam0/frames/{k}"][: len(v)], v)
        assert (f["takes/started"][: len(takes_before)] == takes_before).all()
    with RawSession.open(path) as s:
        assert [(t.take_id, t.status, t.segment) for t in s.takes] == [
            ("A", "superseded", 0),
            ("B", "incomplete", 0),
            ("A2", "complete", 1),
        ]
        assert [g.mode for g in s.segments()] == ["create", "resume"]
        assert "resumed" in s.events().kind
        # A (segment 0) and A2 (segment 1) overlap in host time; each sees only its own frames
        a = s.take_frames("A", "cam0")
        a2 = s.take_frames("A2", "cam0")
        assert (len(a), a.host_ns[0]) == (200, 0)
        assert (len(a2), a2.host_ns[0], set(a2.segment)) == (100, t_boot2, {1})
        assert list(s.take_beats("A2").device_us) == [9]
        b = s.take_frames("B", "cam0")
        assert list(b.index) == list(range(300, 320))


def test_resume_refuses_a_file_that_does_not_read_cleanly(tmp_path):
    path = tmp_path / "s.h5"
    with RawSessionWriter.create(path, _meta()) as w:
        w.begin_take(_take("A", 0))
        w.end_take("A", "complete", 10)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="truncated"):
        RawSessionWriter.resume(path)
    assert len(path.read_bytes()) == len(data) // 2  # untouched


def test_camera_without_tracking_stores_frames_with_no_2d_column(tmp_path):
    """A track = false camera (no markers) records frame times and LED; 2D reads back empty."""
    path = tmp_path / "untracked.h5"
    meta = SessionMetadata("u", "s", 100, "", "0", False)
    with RawSessionWriter.create(path, meta) as w:
        w.add_camera("cam0", "v4l2:/dev/video0", 512, 384, 300.0, [], store_frames=False)
        n = 40
        w.append_frames(
            "cam0",
            np.arange(n),
            1_000 + np.arange(n) * 3_333_333,
            np.full(n, -1),
            np.zeros(n, np.uint32),
            np.zeros((n, 0, 2), np.float32),
            np.linspace(0, 1, n).astype(np.float32),
            None,
        )
    s = RawSession.open(path)
    ft = s.frames("cam0")
    assert len(ft) == 40 and ft.markers2d.shape == (40, 0, 2)
    np.testing.assert_allclose(ft.led[-1], 1.0)


def test_a_time_window_without_a_segment_returns_only_rows_inside_it(tmp_path):
    """After a reboot the host clock restarts: rows of two segments interleave in time, so a
    table is not sorted by host_ns overall. A window over every segment must still return
    exactly the rows inside it, not the span from the first match to the last."""
    path = tmp_path / "s.h5"
    with RawSessionWriter.create(path, _meta()) as w:
        w.add_camera("cam0", "sim:x", 32, 24, 300.0, MARKERS, False)
        w.append_frames("cam0", **_frames(0, 200, 0))
        w.append_beats(np.arange(20), np.arange(20), np.arange(20), np.arange(20) * 10 * PERIOD_NS)
    with RawSessionWriter.resume(path) as w:  # clock restarted at 0: same times again
        w.add_camera("cam0", "sim:x", 32, 24, 300.0, MARKERS, False)
        w.append_frames("cam0", **_frames(0, 200, 0))
        w.append_beats(np.arange(20), np.arange(20), np.arange(20), np.arange(20) * 10 * PERIOD_NS)
    lo, hi = 160 * PERIOD_NS, 170 * PERIOD_NS
    with RawSession.open(path) as s:
        f = s.frames("cam0", lo, hi)
        assert len(f) == 22 and np.all((f.host_ns >= lo) & (f.host_ns <= hi))
        assert list(f.segment) == [0] * 11 + [1] * 11
        assert list(f.index) == list(range(160, 171)) * 2
        b = s.beats(lo, hi)
        assert list(b.index) == [16, 17, 16, 17] and list(b.segment) == [0, 0, 1, 1]
        assert len(s.frames("cam0", lo, None)) == 80  # open-ended: 40 rows of each segment
        assert len(s.frames("cam0", 300 * PERIOD_NS, None)) == 0
        assert len(s.frames("cam0", lo, hi, segment=1)) == 11

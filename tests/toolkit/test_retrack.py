"""`toolkit retrack` on a session recorded by `rig record` with virtual cameras and video on:
the rows tracked again from the stored video are the live 2D rows, bit for bit (compared as
arrays and as the `rig export --what markers2d` CSV)."""

from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest

from tests.rig_process import SIM_METRONOME_TOML, one_take_each, rig_record
from visemecap.rig.cli import main as rig_main
from visemecap.rig.session_file import RawSession
from visemecap.toolkit.cli import main as toolkit_main
from visemecap.toolkit.retrack import compare_with_live, retrack_camera

CAMERA = """[[cameras]]
name = "{0}"
uri = "sim:speaker?camera={0}&fps=60&prerender=4&seed=1"
video = "{1}"
video_slots = 600
"""


def record(tmp_path, videos: dict) -> str:
    cams = "".join(CAMERA.format(n, v) for n, v in videos.items())
    cfg = tmp_path / "rig.toml"
    cfg.write_text(
        f"""[rig]
name = "video"
simulated = true
{SIM_METRONOME_TOML}{cams}
[takes]
count_in_beats = 1
vcv_beats = 2
[recording]
min_free_mb = 1
status_interval_s = 0.5
flush_interval_s = 0.5
fsync = false
"""
    )
    out = tmp_path / "s.h5"
    cmd = rig_record(cfg, out, "--speaker", "t", *one_take_each(600, "--plan", "all"))
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr[-3000:]
    return str(out)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    # HuffYUV: FFV1 (~5x the CPU) falls behind on a machine loaded far beyond its cores;
    # FFV1's exact round trip is in tests/rig/test_video_store.py
    return record(tmp_path_factory.mktemp("retrack"), {"left": "ffvhuff", "right": "ffvhuff"})


def first_left_out(s, cam: str) -> float:
    """host_ns of the first live frame the video lacks (the encoder fell video_slots frames
    behind: possible on a machine loaded far beyond its cores), inf when none. Up to there
    the retracker's state is the live one's; after a frame it never saw it may not be."""
    live = s.frames(cam)
    missing = ~np.isin(live.host_ns, s.video_frames(cam)["host_ns"])
    return float(live.host_ns[missing].min()) if missing.any() else np.inf


def csv_rows_before(path, limits: dict) -> list[str]:
    lines = path.read_text().splitlines()
    keep = [ln for ln in lines[1:] if int(ln.split(",")[3]) < limits[ln.split(",")[1]]]
    return [lines[0], *keep]


def test_retrack_reproduces_the_live_rows_exactly(session, tmp_path, capsys):
    limits = {}
    with RawSession.open(session) as s:
        assert sum(t.status == "complete" for t in s.takes) >= 2
        for cam in ("left", "right"):
            live = s.frames(cam)
            r = retrack_camera(s, cam)
            assert r.files >= 3, "a file per take and one for the frames before the first"
            assert not r.notes
            limits[cam] = first_left_out(s, cam)
            lv, rv = live.host_ns < limits[cam], r.host_ns < limits[cam]
            assert lv.sum() > 100 and lv.sum() == rv.sum()
            np.testing.assert_array_equal(r.index[rv], live.index[lv])
            np.testing.assert_array_equal(r.host_ns[rv], live.host_ns[lv])
            np.testing.assert_array_equal(r.markers2d[rv], live.markers2d[lv])  # NaN == NaN
            np.testing.assert_array_equal(r.led[rv], live.led[lv])
            assert np.isfinite(r.markers2d).any(axis=2).sum() > 1000, "markers were tracked"
    out = tmp_path / "re.csv"
    assert toolkit_main(["retrack", session, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "equal to the live ones on" in err
    live_csv = tmp_path / "live.csv"
    assert rig_main(["export", session, "--what", "markers2d", "--out", str(live_csv)]) == 0
    if all(v == np.inf for v in limits.values()):
        assert out.read_text() == live_csv.read_text()
    assert csv_rows_before(out, limits) == csv_rows_before(live_csv, limits)
    assert len(csv_rows_before(out, limits)) > 100


def test_retrack_of_an_unknown_camera_exits_3(session, tmp_path, capsys):
    assert toolkit_main(["retrack", session, "--camera", "nope", "--out", str(tmp_path / "x")]) == 3
    assert "no camera 'nope'" in capsys.readouterr().err


def test_missing_video_file_is_named_and_rows_before_it_still_match(session, tmp_path):
    import shutil

    copy = tmp_path / "s.h5"
    shutil.copy(session, copy)
    shutil.copytree(session + ".video", str(copy) + ".video")
    with RawSession.open(copy) as s:
        last = [p for p in s.video_files("left")["path"] if (tmp_path / p).exists()][-1]
    (tmp_path / last).unlink()
    with RawSession.open(copy) as s:
        r = retrack_camera(s, "left")
        assert any(last in n and "missing" in n for n in r.notes)
        a = compare_with_live(s, r)
        assert a.frames > 0 and a.live_only > 0
        limit = first_left_out(s, "left")  # the missing file's frames are not "left out"
        live = s.frames("left")
        both = np.isin(live.host_ns, r.host_ns) & (live.host_ns < limit)
        rv = np.isin(r.host_ns, live.host_ns[both])
        np.testing.assert_array_equal(r.markers2d[rv], live.markers2d[both])


def test_killed_rig_leaves_finished_videos_whole_and_retrack_matches(tmp_path):
    """SIGKILL mid-session: the videos of finished takes play whole, the one being written
    is the .part, and retracking agrees with every live row both still have."""
    from tests.rig.test_daemon_e2e import Rig
    from tests.rig.test_daemon_faults import kill_tree
    from visemecap.rig.video import PART, read_video

    cfg = tmp_path / "rig.toml"
    # the config of record(), but a long plan that the kill interrupts
    cams = "".join(CAMERA.format(n, "ffvhuff") for n in ("left",))
    cfg.write_text(
        f"""[rig]
name = "video"
simulated = true
{SIM_METRONOME_TOML}{cams}
[takes]
count_in_beats = 1
vcv_beats = 4
[recording]
min_free_mb = 1
status_interval_s = 0.5
flush_interval_s = 0.5
"""
    )
    out = tmp_path / "s.h5"
    rig = Rig(cfg, out, "--plan", "vcv", "--items", "3", "--reps", "2", "--no-prompt")
    try:
        rig.wait_line(r"event=take-saved", count=2, timeout=180)
        rig.wait_line(r"event=take-begin", count=3, timeout=60)
        # the encoder finishes a take's file a moment after the take (it may lag): kill once
        # the files before the third take (lead-in, take 1, take 2) are renamed into place
        videos = tmp_path / "s.h5.video" / "left"
        deadline = time.monotonic() + 60
        while len(list(videos.glob("*.nut"))) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        kill_tree(rig)
    with RawSession.open(out) as s:
        complete = [t for t in s.takes if t.status == "complete"]
        assert len(complete) >= 2
        files, frames = s.video_files("left"), s.video_frames("left")
        for t in complete:
            ft = s.take_frames(t.take_id, "left")
            rows = np.isin(frames["host_ns"], ft.host_ns)
            numbers = set(frames["file_number"][rows].tolist())
            assert numbers, f"{t.take_id}: its frames are in the video"
            for k in numbers:  # every file holding a finished take's frames is whole
                path = tmp_path / files["path"][int(np.flatnonzero(files["file_number"] == k)[0])]
                assert path.exists() and not path.with_name(path.name + PART).exists()
                # the table may lack the rows of the last second before the kill (not yet
                # flushed), never a frame the file lacks
                n = sum(1 for _ in read_video(path))
                assert n >= int((frames["file_number"] == k).sum())
        parts = list((tmp_path / "s.h5.video" / "left").glob(f"*{PART}"))
        assert len(parts) == 1, "the file being written when the rig died is the .part"
        r = retrack_camera(s, "left")
        limit = first_left_out(s, "left")
        live = s.frames("left")
        lv = (live.host_ns < limit) & np.isin(live.host_ns, r.host_ns)
        rv = (r.host_ns < limit) & np.isin(r.host_ns, live.host_ns)
        assert lv.sum() > 100
        np.testing.assert_array_equal(r.markers2d[rv], live.markers2d[lv])

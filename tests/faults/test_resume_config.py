"""Resuming a session with another config: each segment's config is stored, a change of
cameras is refused (exit 3, nothing written) unless --force, which records it, and
`rig inspect` shows it."""

from __future__ import annotations

import hashlib

from tests.faults.rig_runs import rig
from tests.rig.test_daemon_e2e import Rig, write_config
from visemecap.rig.config_changes import camera_changes, cameras_of
from visemecap.rig.session_file import RawSession

PLAN = ("--plan", "vcv", "--reps", "1", "--no-prompt", "--no-console")


def test_camera_changes_names_what_differs_and_ignores_other_keys():
    one = '[[cameras]]\nname = "left"\nuri = "sim:a"\n'
    assert camera_changes(one, cameras_of(one + "store_every = 3\n")) == []
    assert camera_changes(one, cameras_of(one.replace("sim:a", "sim:b"))) == [
        "camera left uri 'sim:a' -> 'sim:b'"
    ]
    two = one + '[[cameras]]\nname = "right"\nuri = "sim:c"\ntrigger = "external"\n'
    assert camera_changes(one, cameras_of(two)) == ["camera right added (sim:c)"]
    assert camera_changes(two, cameras_of(one)) == ["camera right removed"]
    assert camera_changes(one, cameras_of(one + 'trigger = "free"\n')) == []  # the default
    assert "not comparable" in camera_changes("not = [toml", cameras_of(one))[0]


def test_a_resume_with_other_cameras_is_refused_unless_forced_and_each_segment_keeps_its_config(
    tmp_path,
):
    one, two = tmp_path / "one", tmp_path / "two"
    one.mkdir()
    two.mkdir()
    cfg1 = write_config(one, cameras=1)
    cfg2 = write_config(two, cameras=2)
    out = tmp_path / "s.h5"
    first = Rig(cfg1, out, *PLAN, "--items", "1")
    assert first.wait() == 0, first.log
    # the same cameras, more items: resumed, its config stored as segment 1's
    same = Rig(cfg1, out, *PLAN, "--items", "2")
    assert same.wait() == 0, same.log
    before = hashlib.sha256(out.read_bytes()).hexdigest()
    refused = Rig(cfg2, out, *PLAN, "--items", "3")
    assert refused.wait() == 3, refused.log
    assert "other cameras" in refused.log and "camera right added" in refused.log
    assert "--force" in refused.log and "Traceback" not in refused.log
    assert hashlib.sha256(out.read_bytes()).hexdigest() == before  # nothing written
    forced = Rig(cfg2, out, *PLAN, "--items", "3", "--force")
    assert forced.wait() == 0, forced.log
    with RawSession.open(out) as s:
        configs = s.segment_configs()
        assert sorted(configs) == [0, 1, 2]
        assert configs[0] == configs[1] == cfg1.read_text()
        assert configs[2] == cfg2.read_text()
        ev = s.events()
        (msg,) = [m for k, m in zip(ev.kind, ev.message) if k == "config-changed"]
        assert "camera right added" in msg
        assert sorted({t.segment for t in s.takes if t.status == "complete"}) == [0, 1, 2]
    shown = rig("inspect", str(out))
    assert shown.returncode == 0, shown.stderr
    assert "segment 2 ran with other cameras than segment 1: camera right added" in shown.stdout

"""Corpus plans, resume bookkeeping, and rig config validation."""

import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest
from msgspec.structs import replace

from tests.rig_process import RIG
from visemecap.corpus import load_corpus
from visemecap.errors import ConfigError, InputError
from visemecap.rig.config import load_rig_config
from visemecap.rig.plan import attempts, build_plan, remaining


@dataclass
class T:
    kind: str
    item: str
    repetition: int
    status: str
    take_id: str = "x"


def test_full_vcv_plan_is_items_times_repetitions_repetition_major():
    c = load_corpus()
    plan = build_plan(c, "vcv", 100)
    assert len(plan) == 144 * 10
    assert [e.repetition for e in plan[:144]] == [1] * 144 and plan[144].repetition == 2
    e = plan[0]
    assert (e.kind, e.item, e.prompt, e.sequence) == (
        "vcv",
        "aBa",
        "taBat",
        ("D", "a", "B", "a", "D"),
    )
    assert e.take_id(2) == "vcv-aBa-r01-a2"


def test_all_plan_has_vcv_static_and_words():
    c = load_corpus()
    plan = build_plan(c, "all", 200, reps=1)
    kinds = [e.kind for e in plan]
    assert kinds.count("vcv") == 144 and kinds.count("static") == 14 and kinds.count("word") == 5
    assert {e.speed_spm for e in plan} == {200}
    word = next(e for e in plan if e.item == "JiBeKiRoNa")
    assert word.sequence == ("J", "i", "B", "e", "K", "i", "R", "o", "N", "a")


def test_items_and_reps_limit_and_shuffle_is_a_seeded_permutation():
    c = load_corpus()
    fixed = build_plan(c, "vcv", 100, reps=3, items=4)
    assert len(fixed) == 12
    a = build_plan(c, "vcv", 100, reps=3, items=4, order="shuffle", seed=7)
    b = build_plan(c, "vcv", 100, reps=3, items=4, order="shuffle", seed=7)
    other = build_plan(c, "vcv", 100, reps=3, items=4, order="shuffle", seed=8)
    assert a == b and a != fixed and a != other
    assert sorted(e.key for e in a) == sorted(e.key for e in fixed)


def test_bad_plan_arguments_are_input_errors():
    c = load_corpus()
    with pytest.raises(InputError):
        build_plan(c, "sentences", 100)
    with pytest.raises(InputError):
        build_plan(c, "vcv", 100, reps=0)


def test_remaining_is_what_has_no_complete_take():
    c = load_corpus()
    plan = build_plan(c, "vcv", 100, reps=1, items=4)
    takes = [
        T("vcv", "aBa", 1, "superseded", "a1"),
        T("vcv", "aBa", 1, "complete", "a2"),
        T("vcv", "aBe", 1, "aborted"),
        T("vcv", "aBi", 1, "incomplete"),
    ]
    assert [e.item for e in remaining(plan, takes)] == ["aBe", "aBi", "aBo"]
    assert attempts(plan[0], takes) == (2, "a2")
    assert attempts(plan[3], takes) == (0, None)


def test_shipped_configs_load():
    sim = load_rig_config("sim")
    assert sim.metronome.port == "sim" and len(sim.cameras) == 2 and sim.simulated
    real = load_rig_config("example-v4l2")
    assert real.cameras[0].uri.startswith("v4l2:") and not real.simulated
    over = sim.with_overrides("/dev/ttyACM0", ["sim:speaker?camera=left"])
    assert over.metronome.port == "/dev/ttyACM0" and len(over.cameras) == 1


@pytest.mark.parametrize(
    "text,key",
    [
        ('[metronome]\nbaudrate = "fast"\n', "metronome.baudrate"),
        ('[metronome]\nportt = "x"\n', "metronome.portt"),
        ('[takes]\norder = "random"\n', "takes.order"),
        ('[[cameras]]\nname = "a"\n', "cameras[0].uri"),
        (
            '[[cameras]]\nname = "a"\nuri = "sim:speaker"\n'
            '[[cameras]]\nname = "a"\nuri = "sim:x"\n',
            "cameras",
        ),
        ('[recording]\nmin_free_mb = -1\n', "recording.min_free_mb"),
        ('[metronome.sim]\njitter_ms = [5, 1]\n', "metronome.sim.jitter_ms"),
        ('[rig\n', "(file)"),
        ('[speaker]\nname = "x"\n', "speaker"),
    ],
)
def test_bad_config_names_the_file_and_key(tmp_path, text, key):
    p = tmp_path / "rig.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_rig_config(p)
    assert exc.value.key == key and str(p) in str(exc.value)


def test_missing_config_lists_the_shipped_ones():
    with pytest.raises(InputError, match="sim"):
        load_rig_config("no-such-rig")


CAMERA = '[[cameras]]\nname = "left"\nuri = "{}"\n'


@pytest.mark.parametrize(
    "text,key,allowed",
    [
        (CAMERA.format("sim:speaker?fps=0"), "cameras[0].uri", "1 to 2000"),
        (CAMERA.format("sim:speaker?fps=-60"), "cameras[0].uri", "1 to 2000"),
        (CAMERA.format("sim:speaker?fps=nan"), "cameras[0].uri", "finite"),
        (CAMERA.format("sim:speaker?fps=1e9"), "cameras[0].uri", "1 to 2000"),
        (CAMERA.format("v4l2:/dev/video0?width=0"), "cameras[0].uri", "1 to 16384"),
        (CAMERA.format("foo"), "cameras[0].uri", "'v4l2:', 'file:', 'sim:'"),
        (CAMERA.format("sim:speaker") + "ring_slots = 1\n", "cameras[0].ring_slots", "2 to"),
        (CAMERA.format("sim:speaker") + "fps = 60\n", "cameras[0].fps", "one of the keys name"),
        ("[metronome.sim]\nppm = nan\n", "metronome.sim.ppm", "-10,000 to 10,000"),
        ("[metronome.sim]\nppm = inf\n", "metronome.sim.ppm", "-10,000 to 10,000"),
        ("[metronome.sim]\ndrop_rate = 1.5\n", "metronome.sim.drop_rate", "0 to 1"),
        ("[metronome.sim]\nstart_us = 4294967296\n", "metronome.sim.start_us", "2**32 - 1"),
        ("[metronome]\nsync_interval_s = inf\n", "metronome.sync_interval_s", "0.01 to 60"),
        ("[metronome]\nsync_interval_s = 0\n", "metronome.sync_interval_s", "0.01 to 60"),
        ("[metronome]\nbaudrate = 0\n", "metronome.baudrate", "300 to"),
        ("[metronome]\nhello_timeout_s = -1\n", "metronome.hello_timeout_s", "0.1 to 600"),
        ('[metronome]\nport = ""\n', "metronome.port", "non-empty"),
        ("[takes]\nvcv_beats = 0\n", "takes.vcv_beats", "1 to 256"),
        ("[takes]\nvcv_beats = 4.0\n", "takes.vcv_beats", "integer"),
        ("[takes]\nseed = -1\n", "takes.seed", "0 to"),
        ("[takes]\nbeat_timeout_beats = nan\n", "takes.beat_timeout_beats", "1 to 100"),
        ("[recording]\nflush_interval_s = 0\n", "recording.flush_interval_s", "0.01 to"),
        ("[recording]\nqueue_items = 7\n", "recording.queue_items", "8 to"),
        ("[recording]\nfsync = 1\n", "recording.fsync", "true or false"),
        ("[rig]\nsimulated = \"yes\"\n", "rig.simulated", "true or false"),
    ],
)
def test_values_the_rig_cannot_run_are_refused(tmp_path, text, key, allowed):
    p = tmp_path / "rig.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_rig_config(p)
    assert exc.value.key == key
    assert str(p) in str(exc.value) and allowed in str(exc.value)


def test_non_utf8_config_is_a_config_error(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_bytes(b'[rig]\nname = "caf\xe9"\n')
    with pytest.raises(ConfigError, match="not UTF-8.*line 2"):
        load_rig_config(p)


def test_config_without_cameras_is_refused_for_recording_unless_allowed(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text("[metronome]\nport = 'sim'\n")
    cfg = load_rig_config(p)
    with pytest.raises(ConfigError, match=r"\[\[cameras\]\].*--camera") as exc:
        cfg.require_cameras()
    assert exc.value.key == "cameras"
    cfg.with_overrides(cameras=["sim:speaker"]).require_cameras()
    p.write_text("[recording]\nallow_no_cameras = true\n")
    load_rig_config(p).require_cameras()


def test_defaults_are_the_declared_ones_and_stated_once(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text("")
    cfg = load_rig_config(p)
    assert cfg.name == "rig" and not cfg.simulated and cfg.cameras == ()
    assert cfg.metronome.sync_interval_s == 0.2 and cfg.metronome.sim.jitter_ms == (0.1, 5.0)
    assert cfg.takes.beats_for("word") == 8 and cfg.recording.frame_batch == 30
    # the loader holds no default of its own: every one comes from the declarations
    source = (Path(__file__).parents[2] / "rig" / "config.py").read_text()
    loader = source[source.index("def load_rig_config") :]
    assert "0.2" not in loader and "512" not in loader


def _rig(*args):
    return subprocess.run(
        RIG + list(args),
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.parametrize(
    "command,text",
    [
        ("record", CAMERA.format("sim:speaker?fps=0")),
        ("record", "[metronome]\nport = 'sim'\n"),
        ("record", "[metronome]\nsync_interval_s = inf\n"),
        ("check", "[metronome.sim]\nppm = nan\n"),
        ("check", b"[rig]\nname = '\xff'\n"),
    ],
)
def test_bad_config_through_the_cli_exits_3_without_traceback(tmp_path, command, text):
    p = tmp_path / "bad.toml"
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    args = [command, "--config", str(p)]
    args += ["--out", str(tmp_path / "s.h5")] if command == "record" else ["--seconds", "1"]
    r = _rig(*args)
    assert r.returncode == 3, r.stderr
    assert "Traceback" not in r.stderr and str(p) in r.stderr
    assert not (tmp_path / "s.h5").exists()


def test_camera_override_with_a_bad_uri_exits_3_without_traceback(tmp_path):
    r = _rig(
        "record",
        "--config",
        "sim",
        "--camera",
        "sim:speaker?fps=0",
        "--out",
        str(tmp_path / "s.h5"),
    )
    assert r.returncode == 3 and "fps" in r.stderr and "1 to 2000" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "s.h5").exists()


def test_a_table_changed_in_code_is_checked_too():
    cfg = load_rig_config("sim")
    with pytest.raises(InputError, match="jitter_ms.*min <= max"):
        replace(cfg.metronome.sim, jitter_ms=(5.0, 1.0))
    with pytest.raises(InputError, match="fps"):
        cfg.with_overrides(cameras=["sim:speaker?fps=-1"])

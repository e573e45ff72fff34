"""Corpus plans, resume bookkeeping, and rig config validation."""

from dataclasses import dataclass

import pytest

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
            '[[cameras]]\nname = "a"\nuri = "sim:speaker"\n[[cameras]]\nname = "a"\nuri = "sim:x"\n',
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

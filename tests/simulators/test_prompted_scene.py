"""The prompted virtual speaker: at rest until told, then says the prompt on its beats; two
scenes told the same thing agree; the truth it writes is what it renders."""

from __future__ import annotations

import numpy as np
import pytest

from visemecap.simulators.prompted_scene import PromptedSpeakerScene, load_truth

SPM = 200
PERIOD = 60.0 / SPM
ENTRIES = [
    ("vcv", "aBa", ("D", "a", "B", "a", "D"), SPM, 1, 4 * PERIOD),
    ("static", "NEUTRAL", ("NEUTRAL",), SPM, 1, 10 * PERIOD),
]


@pytest.fixture(scope="module")
def told(tmp_path_factory):
    """Two scenes (two cameras) told the same VCV take at 5 s."""
    folder = tmp_path_factory.mktemp("truth")
    scenes = [PromptedSpeakerScene(seed=0, truth_dir=folder if k == 0 else None) for k in range(2)]
    for s in scenes:
        s.t0_ns = 10**12
        s.prepare(ENTRIES)
        s.say(
            "vcv",
            ENTRIES[0][2],
            SPM,
            5.0,
            window_s=4 * PERIOD,
            item="aBa",
            repetition=1,
            beat_period_s=PERIOD,
            take_id="vcv-aBa-r01-a1",
        )
    return scenes, folder


def test_at_rest_before_the_prompt_and_moving_after_it(told):
    scenes, _ = told
    s = scenes[0]
    rest = s.articulation(np.linspace(0.0, 4.99, 50))
    assert np.abs(rest).max() == 0.0
    speech = s.articulation(np.linspace(5.0, 5.0 + 4 * PERIOD, 100))
    assert np.abs(speech).max() > 0.1
    # after the utterance it fades to rest without a jump (steps of 1 ms stay tiny)
    end = s._segments[-1].end_s
    tail = s.articulation(np.arange(end - 0.05, end + 0.5, 0.001))
    assert np.abs(tail[-1]).max() == 0.0
    assert np.abs(np.diff(tail, axis=0)).max() < 1e-3


def test_two_cameras_told_the_same_see_the_same_face(told):
    (a, b), _ = told
    t = np.linspace(0, 8, 500)
    np.testing.assert_array_equal(a.markers_world(t), b.markers_world(t))


def test_led_beats_on_the_window_grid(told):
    s = told[0][0]
    beats = s.beats_between(4.0, 6.0)
    np.testing.assert_allclose(np.diff(beats), PERIOD)
    assert np.min(np.abs(beats - 5.0)) < 1e-9


def test_truth_file_is_what_the_scene_renders(told):
    scenes, folder = told
    tr = load_truth(folder)["vcv-aBa-r01-a1"]
    s = scenes[0]
    assert tr["sequence"] == ("D", "a", "B", "a", "D")
    t_s = (tr["times_ns"] - s.t0_ns) * 1e-9
    np.testing.assert_allclose(tr["pcs"], s.speaker.pcs_of(s.articulation(t_s)), atol=1e-9)
    assert tr["window_start_ns"] == s.t0_ns + 5 * 10**9
    # V1 just after beat 1, C just after beat 2 (the speaker's phase and production lag)
    inst = (tr["instants_ns"] - tr["window_start_ns"]) * 1e-9
    assert 0 < inst[1] - PERIOD < 0.15 and 0 < inst[2] - 2 * PERIOD < 0.15
    assert np.all(np.diff(inst) > 0)


def test_static_hold_is_in_the_middle_of_the_take(told):
    s = PromptedSpeakerScene(seed=0)
    s.prepare([("static", "B", ("B",), SPM, 1, 10 * PERIOD)])
    rec = s.say("static", ("B",), SPM, 1.0, window_s=10 * PERIOD, item="B", beat_period_s=PERIOD)
    mid = (rec["instants_ns"][0] - rec["window_start_ns"]) * 1e-9
    assert abs(mid - 5 * PERIOD) < 1e-6

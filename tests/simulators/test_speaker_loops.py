"""The speaker's compiled loops (simulators/speaker_loops.py) against the NumPy code they
replaced (tests/simulators/reference_speaker.py): the same bits on a whole session."""

import numpy as np
import pytest

import tests.simulators.reference_speaker as reference_module
from tests.simulators.reference_speaker import ReferenceSpeaker
from visemecap.corpus import load_corpus
from visemecap.kinematics import ARTICULATION_HZ
from visemecap.simulators import corpus as corpus_module
from visemecap.simulators.corpus import simulate_session
from visemecap.simulators.generators import make_speaker
from visemecap.simulators.speaker import SyntheticSpeaker

CORPUS = load_corpus()
UTTERANCE_ARRAYS = (
    "times_s",
    "pcs",
    "params",
    "instants_s",
    "targets_pc",
    "produced_pc",
    "scheduled_s",
    "visible",
    "determinate",
)


def _reference_session(monkeypatch, speaker, speed, **kwargs):
    """``simulate_session`` with the reference speaker in place of the task-dynamics one."""
    monkeypatch.setattr(
        corpus_module,
        "make_speaker",
        lambda generator, preset, **kw: ReferenceSpeaker(preset, **kw),
    )
    session = simulate_session(speaker, speed, **kwargs)
    monkeypatch.undo()
    return session


def _assert_same_session(new, ref):
    """Every number a simulated session holds (what write_session stores and more)."""
    assert len(new.takes) == len(ref.takes)
    np.testing.assert_array_equal(new.beat_times_s, ref.beat_times_s)
    for a, b in zip(new.takes, ref.takes):
        assert (a.take_id, a.kind, a.item, a.start_s) == (b.take_id, b.kind, b.item, b.start_s)
        np.testing.assert_array_equal(a.measured_pcs, b.measured_pcs, err_msg=a.take_id)
        for name in UTTERANCE_ARRAYS:
            x, y = getattr(a.utterance, name), getattr(b.utterance, name)
            assert x.dtype == y.dtype, (a.take_id, name)
            np.testing.assert_array_equal(x, y, err_msg=f"{a.take_id} {name}")


@pytest.mark.parametrize(
    "speaker, speed, kwargs",
    [
        ("female", 100, {"seed": 0}),  # the whole session: 14 static, 1440 VCV, 50 word takes
        ("male", 200, {"seed": 4, "items": 24, "reps": 2}),  # the other preset and tempo
    ],
)
def test_compiled_loops_simulate_a_session_bit_for_bit_as_the_numpy_code(
    monkeypatch, speaker, speed, kwargs
):
    """Truth curves, articulation, instants, visibility, determinacy and the measured curves:
    identical bits (the loops do each element's operations in the NumPy code's order)."""
    ref = _reference_session(monkeypatch, speaker, speed, **kwargs)
    new = simulate_session(speaker, speed, **kwargs)
    _assert_same_session(new, ref)
    vis = np.concatenate([t.utterance.visible for t in new.takes if t.kind != "static"])
    det = np.concatenate([t.utterance.determinate for t in new.takes if t.kind != "static"])
    # both outcomes of both flags occur, so the comparison covered every branch of the search
    assert 0 < vis.mean() < 1 and 0 < det.mean() < 1


def test_instants_under_other_band_limits_and_of_other_generators_match_the_reference():
    """The single-take path (``production_instants``, used with other cut-offs and by the
    generators that draw PC curves) is the same search."""
    new = SyntheticSpeaker("female", seed=7)
    ref = ReferenceSpeaker("female", seed=7)
    plans = [new.vcv_plan(it, 200, 1) for it in CORPUS.vcv_items[::9]]
    plans.append(new.word_plan(CORPUS.words[3].sequence, 100, 2))
    for utt in new.speak_many(plans):
        for cutoff in (ARTICULATION_HZ, 6.0, None):
            for x, y in zip(
                new.production_instants(utt, cutoff), ref.production_instants(utt, cutoff)
            ):
                np.testing.assert_array_equal(x, y)
    dominance = make_speaker("dominance", "male", seed=1)
    for utt in dominance.speak_many(plans[:4]):
        tau = utt.scheduled_s
        onset = tau - dominance.preset.lead_s * (utt.plan.speed_spm / 100.0) ** -0.5
        got = dominance._instants(utt.plan, utt.pcs, onset, tau, ARTICULATION_HZ)
        want = ReferenceSpeaker._instants(dominance, utt.plan, utt.pcs, onset, tau, ARTICULATION_HZ)
        for x, y in zip(got, want):
            np.testing.assert_array_equal(x, y)


def test_the_reference_in_blocks_of_steps_is_the_reference_step_by_step(monkeypatch):
    """The reference's activations computed for blocks of steps of many plans at once are the
    bits of one step and one plan at a time, so the compiled loops equal the plainest form."""
    sp = SyntheticSpeaker("female", seed=2)
    plans = [sp.vcv_plan(it, 100, r) for it in CORPUS.vcv_items[:4] for r in (1, 2)]
    plans.append(sp.word_plan(CORPUS.words[0].sequence, 200, 1))
    fast = sp.speak_many(plans)
    ref = ReferenceSpeaker("female", seed=2)
    monkeypatch.setattr(reference_module, "STEP_BLOCK", 1)
    for plan, f in zip(plans, fast):
        slow = ref.speak_many([plan])[0]  # one plan, one step at a time
        for name in UTTERANCE_ARRAYS:
            np.testing.assert_array_equal(getattr(f, name), getattr(slow, name))

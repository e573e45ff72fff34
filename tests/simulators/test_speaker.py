"""The synthetic speaker: deterministic, consistent with its own truth, and coarticulating
through its mechanisms (pliancy, dynamics), as docs/speaker-model.md describes."""

import dataclasses

import numpy as np
import pytest

from visemecap.corpus import load_corpus
from visemecap.default_face import PARAMS
from visemecap.kinematics import ARTICULATION_HZ, articulation_speed
from visemecap.simulators.speaker import DETERMINATE_FRAMES, PRESETS, VISIBLE_DIP, SyntheticSpeaker

CORPUS = load_corpus()
LIP_OPEN, JAW = PARAMS.index("lip_open"), PARAMS.index("jaw")


@pytest.fixture(scope="module")
def female():
    return SyntheticSpeaker("female", seed=3)


def test_same_seed_same_execution_and_subsets_simulate_alike():
    a, b = SyntheticSpeaker("male", seed=5), SyntheticSpeaker("male", seed=5)
    plans = [a.vcv_plan(it, 200, r) for it in CORPUS.vcv_items[:3] for r in (1, 2)]
    ua, ub = a.speak_many(plans), b.speak_many(plans[::-1])[::-1]
    for x, y in zip(ua, ub):
        np.testing.assert_array_equal(x.pcs, y.pcs)
        np.testing.assert_array_equal(x.instants_s, y.instants_s)
    other = SyntheticSpeaker("male", seed=6).speak(plans[0])
    assert np.abs(other.pcs - ua[0].pcs).max() > 0.05


def test_curves_and_truth_agree(female):
    u = female.speak_vcv(CORPUS.item("eKo"), 100, 2)
    assert u.pcs.shape == (len(u.times_s), 7)
    np.testing.assert_allclose(np.diff(u.times_s), 1 / 300, rtol=1e-9)
    assert len(u.instants_s) == 5 and np.all(np.diff(u.instants_s) > 0)
    for j in range(7):  # produced values are the curve at the true instants
        np.testing.assert_allclose(
            u.produced_pc[:, j], np.interp(u.instants_s, u.times_s, u.pcs[:, j])
        )
    # each visible true instant is a minimum of the articulation speed (a turn or a dwell)
    speed = articulation_speed(u.pcs, 300)
    for t in u.instants_s[u.visible]:
        k = int(round(t * 300))
        assert speed[k] <= speed[k - 3 : k + 4].min() + 1e-6
    assert not u.visible[0]  # the carrier /t/ leaving rest is a pass-through into V1
    # the utterance starts at rest: the neutral pose's PCs
    neutral = female.model.project(female.model.neutral)
    np.testing.assert_allclose(u.pcs[0], neutral, atol=1e-9)


def test_true_instants_are_well_posed_and_the_raw_speed_minimum_is_not(female):
    """Perturbing the noise-free curve by white noise a third of the rig's (0.01 mm) leaves
    the band-limited truth in place (95% within 1 frame; measured 0.26); the raw curve's speed
    minimum, the previous convention, jumps between dips a few ms wide (its 95th percentile
    moves by more than 10 frames; measured 42), which is why no labeller could be held to it."""
    rng = np.random.default_rng(11)
    us = female.speak_many([female.vcv_plan(it, 100, 1) for it in CORPUS.vcv_items[::4]])
    moved = {ARTICULATION_HZ: [], None: []}
    for u in us:
        shaken = dataclasses.replace(u, pcs=u.pcs + rng.normal(0, 0.01, u.pcs.shape))
        for cutoff in moved:
            ref, vis, _ = female.production_instants(u, cutoff)
            new, vis2, _ = female.production_instants(shaken, cutoff)
            both = vis & vis2
            moved[cutoff].append(np.abs(new - ref)[both] * 300)
    band, raw = (np.concatenate(moved[c]) for c in (ARTICULATION_HZ, None))
    assert np.percentile(band, 95) <= 1.0
    assert np.percentile(raw, 95) > 10.0


def test_determinate_instants_do_not_follow_the_window_edges(female):
    """Moving every scheduled instant (so both edges of every part) by one jitter sigma
    leaves the determinate instants within DETERMINATE_FRAMES; some visible ones do move."""
    us = female.speak_many([female.vcv_plan(it, 100, 1) for it in CORPUS.vcv_items[::2]])
    lead = female.preset.lead_s
    moved_any = False
    for u in us:
        for d in (-female.preset.jitter_s, female.preset.jitter_s):
            tau = u.scheduled_s + d
            inst, vis, _ = female._instants(u.plan, u.pcs, tau - lead, tau, ARTICULATION_HZ)
            det = u.determinate & vis
            assert np.all(np.abs(inst - u.instants_s)[det] * 300 <= DETERMINATE_FRAMES + 1e-9)
            assert det.sum() == u.determinate.sum()  # still visible where determinate
            moved_any |= bool(np.any(np.abs(inst - u.instants_s)[u.visible & vis] * 300 > 3))
    assert moved_any  # the shifts are large enough to move the others
    det = np.array([u.determinate for u in us])
    vis = np.array([u.visible for u in us])
    assert det[vis].mean() > 0.85  # at 100 spm most visible instants are determinate
    assert det[:, 1].all()  # the first vowel's turning point always is


def test_a_visible_instant_is_a_real_slowing_not_a_shoulder():
    """At 200 spm the movement out of the last vowel often only *flattens* where the final /t/
    is due; the truth calls a viseme visible only where the speed dips by VISIBLE_DIP on both
    sides within its part (every part lies within 0.2 s of its instant, so the rise over
    ±0.2 s is at least that), and then the flattened final /t/s are not visible."""
    male = SyntheticSpeaker("male", seed=3)
    us = male.speak_many([male.vcv_plan(it, 200, 1) for it in CORPUS.vcv_items[::3]])
    for u in us:
        speed = articulation_speed(u.pcs, 300)
        for t in u.instants_s[u.visible]:
            k = int(round(t * 300))
            left, right = speed[max(k - 60, 0) : k + 1], speed[k : k + 61]
            assert min(left.max(), right.max()) - speed[k] >= VISIBLE_DIP - 0.05
    assert np.mean([u.visible[4] for u in us]) < 0.5  # the final /t/ mostly a shoulder


def test_most_visemes_are_visibly_produced(female):
    us = female.speak_many([female.vcv_plan(it, 100, 1) for it in CORPUS.vcv_items])
    visible = np.array([u.visible for u in us])
    assert visible[:, 1:].mean() > 0.85  # all but the initial carrier (measured 0.90)


def test_vcv_timing_follows_the_protocol(female):
    for spm in (100, 200):
        period = 60 / spm
        u = female.nominal(female.vcv_plan(CORPUS.item("aNa"), spm, 1))
        v1, c = u.scheduled_s[1], u.scheduled_s[2]
        assert v1 == pytest.approx(period + PRESETS["female"].phase_s, abs=1e-6)  # V1 on beat 1
        assert c == pytest.approx(2 * period + PRESETS["female"].phase_s, abs=1e-6)  # C on beat 2
        assert u.scheduled_s[0] < v1 < c < u.scheduled_s[3] < u.scheduled_s[4]


def test_stiff_bilabial_closure_resists_context_and_pliant_d_does_not(female):
    def closest(consonant, k):
        out = []
        for item in [it for it in CORPUS.vcv_items if it.c == consonant]:
            u = female.nominal(female.vcv_plan(item, 100, 1))
            win = np.abs(u.times_s - u.scheduled_s[2]) < 0.1
            seg = u.params[win, k]
            out.append(seg[np.argmin(np.abs(seg - female.viseme_target(consonant)[k]))])
        return np.array(out) - female.viseme_target(consonant)[k]

    b_lips = closest("B", LIP_OPEN)
    d_jaw = closest("D", JAW)
    assert np.abs(b_lips).max() < 0.2  # mm: /b/ closes its lips in every vowel context
    assert d_jaw.std() > 5 * b_lips.std()  # /d/'s jaw follows its vowels


def test_faster_tempo_undershoots_more_and_static_differs_from_context(female):
    static_a = female.nominal(female.static_plan("a")).produced_pc[0, 0]
    undershoot = {}
    for spm in (100, 200):
        vals = [
            female.nominal(female.vcv_plan(it, spm, 1)).produced_pc[1, 0]
            for it in CORPUS.vcv_items
            if it.v1 == "a"
        ]
        undershoot[spm] = static_a - np.mean(vals)
    assert undershoot[100] > 0.5  # mm of PC1: in context /a/ opens less than held /a/
    assert undershoot[200] > undershoot[100] + 0.5


def test_repetitions_vary_in_timing_and_shape(female):
    us = [female.speak_vcv(CORPUS.item("oLa"), 100, r) for r in range(1, 11)]
    inst = np.array([u.instants_s for u in us])
    pc1 = np.array([u.produced_pc[:, 0] for u in us])
    assert 0.003 < inst[:, 1].std() < 0.05  # s
    assert pc1[:, 1].std() > 0.05  # mm


def test_presets_differ():
    plan_f = SyntheticSpeaker("female").nominal(
        SyntheticSpeaker("female").vcv_plan(CORPUS.item("aBa"), 100, 1)
    )
    m = SyntheticSpeaker("male")
    plan_m = m.nominal(m.vcv_plan(CORPUS.item("aBa"), 100, 1))
    assert abs(plan_f.produced_pc[1, 0] - plan_m.produced_pc[1, 0]) > 0.5


def test_markers_move_with_the_face_and_head_moves_rigidly(female):
    u = female.speak_word(CORPUS.words[0].sequence, 100, 1)
    n_mesh = female.model.n_mesh_markers
    assert u.markers_world.shape == (len(u.times_s), len(female.model.marker_names), 3)
    head = u.markers_head
    assert np.ptp(head[:, :n_mesh], axis=0).max() > 3  # mm: lips and jaw move
    np.testing.assert_allclose(np.ptp(head[:, n_mesh:], axis=0), 0, atol=1e-9)  # rigid ones don't
    rigid = u.markers_world[:, n_mesh:]
    d = np.linalg.norm(rigid[:, 0] - rigid[:, 1], axis=1)
    np.testing.assert_allclose(d, d[0], atol=1e-9)  # head motion is rigid
    assert np.ptp(rigid[:, 0], axis=0).max() > 0.5  # and present (mm)

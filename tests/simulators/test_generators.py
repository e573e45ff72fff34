"""Speaker generators: each mechanism does what docs/speaker-model.md says it does."""

import numpy as np
import pytest

from visemecap.corpus import load_corpus
from visemecap.simulators.generators import (
    GENERATORS,
    RANGE_HALF_WIDTH,
    ConstraintSpeaker,
    make_speaker,
)
from visemecap.simulators.speaker import SyntheticSpeaker

CORPUS = load_corpus()


def _nominal(generator, item, speed=100):
    sp = make_speaker(generator, "female", seed=0, fps=300.0)
    return sp, sp.nominal(sp.vcv_plan(CORPUS.item(item), speed, 1))


def test_registry_and_default():
    assert GENERATORS[0] == "task-dynamics"
    assert type(make_speaker()) is SyntheticSpeaker
    with pytest.raises(ValueError, match="unknown generator"):
        make_speaker("spline")


def test_only_task_dynamics_targets_depend_on_the_neighbours():
    # V1 = 'a' in two contexts (aBa: followed by B; aNo: followed by N)
    td = [_nominal("task-dynamics", i)[1].targets_pc[1] for i in ("aBa", "aNo")]
    assert np.abs(td[0] - td[1]).max() > 0.01  # the springs move it (0.04 PC units here)
    for g in ("null-context", "position-only"):
        a = [_nominal(g, i)[1].targets_pc[1] for i in ("aBa", "aNo")]
        np.testing.assert_allclose(a[0], a[1], atol=1e-12)


def test_null_context_has_the_isolated_target_at_every_position_position_only_does_not():
    sp, u = _nominal("null-context", "aBa")
    iso = sp.pcs_of(sp.viseme_target("a"))
    np.testing.assert_allclose(u.targets_pc[1], iso, atol=1e-12)
    np.testing.assert_allclose(u.targets_pc[3], iso, atol=1e-12)
    _sp, p = _nominal("position-only", "aBa")
    assert np.abs(p.targets_pc[1] - p.targets_pc[3]).max() > 0.05  # V1 and V2 differ


def test_dominance_speaker_is_the_blend_of_its_known_parameters():
    sp, u = _nominal("dominance", "aBa")
    rest = sp.pcs_of(sp.viseme_target("NEUTRAL"))
    seg_t = np.concatenate([[u.times_s[0]], u.scheduled_s, [u.times_s[-1]]])
    tg = np.vstack([rest, [sp.pcs_of(sp.viseme_target(v)) for v in u.sequence], rest])
    par = [sp.dominance_parameters(v) for v in u.sequence]
    k = 300  # one frame, written out
    t = u.times_s[k]
    d = [np.exp(-6.0 * abs(t - seg_t[0]))]
    for (a, tb, ta, c), ts in zip(par, u.scheduled_s):
        d.append(a * np.exp(-(tb if ts > t else ta) * abs(t - ts) ** c))
    d.append(np.exp(-6.0 * abs(t - seg_t[-1])))
    d = np.array(d)
    np.testing.assert_allclose(u.pcs[k], d @ tg / d.sum(), rtol=1e-10, atol=1e-12)
    # a held viseme gets within 0.5 % of its isolated target in the middle of the hold (the
    # rest segments 1.2 s away keep a dominance of e^{-7.2} each)
    h = sp.nominal(sp.static_plan("o"))
    mid = len(h.times_s) // 2
    iso = sp.pcs_of(sp.viseme_target("o"))
    assert np.linalg.norm(h.pcs[mid] - iso) < 0.005 * np.linalg.norm(iso - rest)
    assert np.isnan(h.params).all()


def test_constraint_speaker_meets_its_known_ranges_and_zero_acceleration():
    sp, u = _nominal("constraint", "aNo")
    assert isinstance(sp, ConstraintSpeaker)
    nominal = sp.pcs_of(
        SyntheticSpeaker._context_targets(sp, [u.sequence], u.scheduled_s[None], [None])[0][0]
    )
    half = sp.range_half_width()
    assert half.shape == (7,) and np.all(half > 0)
    at = np.stack([np.interp(u.scheduled_s, u.times_s, u.pcs[:, j]) for j in range(7)], 1)
    # gamma is the smallest feasible, so the curve is pressed against the range limits: inside
    # them up to the linear interpolation between frames
    tol = 0.01 * half
    assert np.all(at >= nominal - half - tol) and np.all(at <= nominal + half + tol)
    assert RANGE_HALF_WIDTH > 0
    acc = np.gradient(np.gradient(u.pcs[:, 0], u.times_s), u.times_s)
    scale = np.abs(acc).max()
    at_targets = np.interp(u.scheduled_s, u.times_s, acc)
    assert np.all(np.abs(at_targets) < 0.05 * scale)  # Eq. 2.7 as printed


def test_simulate_corpus_cli_takes_a_generator(tmp_path, capsys):
    from visemecap.toolkit.analysis_file import AnalysisFile
    from visemecap.toolkit.cli import main as toolkit_main

    argv = ["simulate-corpus", "--out", str(tmp_path), "--items", "aBa", "--reps", "1"]
    assert toolkit_main([*argv, "--plan", "vcv", "--generator", "dominance"]) == 0
    assert "dominance speaker" in capsys.readouterr().out
    with AnalysisFile.open(tmp_path / "female-100spm.analysis.h5") as a:
        assert len(list(a.iter_takes())) == 1
    with pytest.raises(SystemExit) as exc:
        toolkit_main([*argv, "--generator", "nonsense"])
    assert exc.value.code == 2


def test_camera_scene_refuses_a_generator_without_articulation():
    from visemecap.simulators.prompted_scene import PromptedSpeakerScene

    with pytest.raises(ValueError, match="articulatory generator"):
        PromptedSpeakerScene(generator="constraint")
    assert PromptedSpeakerScene(generator="null-context").speaker.generator == "null-context"

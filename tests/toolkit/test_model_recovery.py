"""Model recovery at small size: the decisive cells of the generator x finding matrix.

16 VCV items (every vowel and seven consonants) x 3 repetitions, female 100 spm, PC1, the
Table 4 experiments and the interpolating splines, in sample and leave-one-repetition-out.
What each cell may say is argued in docs/speaker-model.md; what these tests assert is what the
method was found to support (docs/evaluation.md, "Model recovery"), not what the paper claims.
"""

import pytest

from visemecap.toolkit.evaluation.experiments import EvaluationSettings
from visemecap.toolkit.evaluation.findings import FINDINGS
from visemecap.toolkit.evaluation.recovery import gain, matrix, recover

ITEMS = "aBa,aBo,iBe,oBi,eNa,oNo,iNi,aNe,aKi,eKo,oLa,iLe,eFa,oFi,aCHo,iCHa"
SETTINGS = EvaluationSettings(experiments=tuple(range(16)) + (16, 17, 18, 19))


@pytest.fixture(scope="module")
def recovered(tmp_path_factory):
    root = tmp_path_factory.mktemp("recovery")
    run = {
        g: recover(g, root, reps=3, items=ITEMS, settings=SETTINGS, workers=1, crossval=True)
        for g in ("task-dynamics", "null-context", "constraint")
    }
    run["constraint-oracle"] = recover(
        "constraint",
        root / "oracle",
        reps=3,
        items=ITEMS,
        settings=SETTINGS,
        workers=1,
        oracle_labels=True,
    )
    return run


def test_null_context_type3_gain_is_only_what_the_dynamics_produce(recovered):
    """Without context-dependent targets, finer types still win out of sample: the damped
    articulators undershoot towards the neighbours, so an item's produced values do depend on
    its context and Type 3 centres capture that. The method cannot tell this from context in
    the targets; what it must show is that the gain is smaller than where the targets are
    context-dependent too (task-dynamics): no gain beyond the dynamics'."""
    null, td = recovered["null-context"], recovered["task-dynamics"]
    for a, b in ((9, 7), (6, 4)):  # Type 3 vs Type 1: constraints, least-curvature spline
        g_null, g_td = gain(null, "vcv-loro", a, b), gain(td, "vcv-loro", a, b)
        assert g_td < g_null < 0.05, (a, b, g_null, g_td)


def test_null_context_coarticulated_gain_over_static_is_smaller_than_with_context(recovered):
    """Coarticulated centres beat static ones on null-context too (held visemes reach the
    isolated target, in context the dynamics undershoot it): that share is the dynamics'. With
    context-dependent targets the Type 3 centres gain more."""
    null, td = recovered["null-context"], recovered["task-dynamics"]
    assert gain(td, "vcv-loro", 6, 0) < gain(null, "vcv-loro", 6, 0)


def test_constraint_speaker_type3_constraints_beat_every_spline_with_true_instants(recovered):
    """On data made by the constraint model, its matching experiment (Type 3 centres and
    ranges) beats both splines through the same centres, when the instants are the true ones."""
    oracle = recovered["constraint-oracle"]
    for spline in (6, 19):
        pair = next(
            c
            for (s, _k), v in oracle.verdicts.items()
            if s == "vcv"
            for c in v.pairs
            if (c.a, c.b) == (9, spline)
        )
        assert pair.verdict == "holds", (spline, pair)


def test_constraint_speaker_labeller_loses_the_gain(recovered):
    """With the automatic labeller the same gain shrinks: Eq. 2.7 (S'' = 0 at every target)
    removes the turning points the labeller looks for, so its instants are not the model's
    and the constraint curve is pinned at the wrong times. Shown, not hidden."""
    auto, oracle = recovered["constraint"], recovered["constraint-oracle"]
    for spline in (6, 19):
        assert gain(oracle, "vcv", 9, spline) < gain(auto, "vcv", 9, spline)


def test_matrix_prints_every_finding_for_every_generator(recovered):
    text = matrix([recovered["task-dynamics"], recovered["null-context"]])
    assert "type3-type2-type1" in text and "null-context" in text
    assert len(text.splitlines()) == 2 + len(FINDINGS)

"""The exact solver against independent ones (clarabel, SLSQP), the paper's iteration, gamma
selection, infeasibility reports, the spline baseline and the batch / experiment APIs."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from visemecap.corpus import load_corpus
from visemecap.errors import InfeasibleError
from visemecap.toolkit.synthesis import (
    SynthesisConfig,
    SynthesisInfeasibleError,
    Targets,
    gamma_from_curves,
    spline_baseline,
    synthesize,
    synthesize_batch,
    synthesize_experiment,
)
from visemecap.toolkit.synthesis.gamma import auto_gamma
from visemecap.toolkit.synthesis.infeasible import _items, _min_gamma, _Rows
from visemecap.toolkit.synthesis.problem import build_columns, build_structure

from .test_synthesis_properties import problems

SETTINGS = settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(problems(max_targets=6), st.floats(1.02, 2.5))
def test_clarabel_reaches_the_same_objective_on_random_feasible_problems(targets, slack):
    cfg = SynthesisConfig(start_value=0.0, end_value=0.0)
    gamma = float(auto_gamma(build_structure(targets, cfg), targets, cfg)[0]) * slack
    ours = synthesize(targets, cfg.with_(gamma=gamma))
    ref = synthesize(targets, cfg.with_(gamma=gamma), solver="clarabel")  # interior point
    assert ref.status == "optimal"
    theirs = ref.objective[0]
    assert abs(ours.objective[0] - theirs) <= 1e-7 * max(1.0, abs(theirs))


def test_slsqp_reference_agrees_and_the_paper_iteration_is_feasible_but_not_better():
    t = Targets(
        [0.15, 0.35, 0.5, 0.7],
        [0.0, 1.5, -1.0, 0.5],
        [-0.3, 1.1, -1.3, 0.2],
        [0.3, 1.9, -0.7, 0.8],
        start_s=0.0,
        end_s=0.9,
    )
    cfg = SynthesisConfig(gamma=350.0, start_value=0.0, end_value=0.0)  # minimum is 283
    exact = synthesize(t, cfg)
    ref = synthesize(t, cfg, solver="slsqp")
    assert ref.status == "optimal"
    assert ref.objective[0] == pytest.approx(exact.objective[0], rel=1e-6)
    free = cfg.with_(global_accel=False, gamma=None)
    paper = synthesize(t, free, solver="paper")
    assert paper.status == "converged"
    s = paper.evaluate(t.times_s)[:, 0]
    assert np.all(s >= t.lower[:, 0] - 1e-6) and np.all(s <= t.upper[:, 0] + 1e-6)
    assert paper.objective[0] >= synthesize(t, free).objective[0] - 1e-12


@SETTINGS
@given(problems(max_targets=6))
def test_auto_gamma_is_the_smallest_feasible_gamma_within_its_tolerance(targets):
    cfg = SynthesisConfig(start_value=0.0, end_value=0.0)
    st = build_structure(targets, cfg)
    g_auto = float(auto_gamma(st, targets, cfg)[0])
    cols = build_columns(st, targets, cfg.with_(global_accel=False, gamma=None), np.array([np.nan]))
    rows = _Rows(st)
    free = cfg.with_(global_accel=False, gamma=None)
    g_lp = _min_gamma(_items(st, cols, targets, free, 0, rows), rows)
    # Absolute slack: where only a flat curve fits (smallest gamma 0) bisection ends at its
    # floor, a tiny fraction of the problem's acceleration scale; allow 1e-9 of that scale.
    unconstrained = synthesize(targets, free)
    free_acc = np.abs(unconstrained.evaluate(np.linspace(*unconstrained.domain_s, 2001), 2)).max()
    floor = 1e-9 * max(free_acc, 1.0)
    assert g_lp <= g_auto * (1 + 1e-6) + 1e-9
    assert g_auto <= g_lp * (1 + 1.5e-3) + floor
    res = synthesize(targets, cfg.with_(gamma="auto"))
    assert res.gamma[0] == pytest.approx(g_auto)


def test_infeasible_request_names_the_conflicting_groups_and_targets():
    # a wide open target between two closed ones 100 ms apart cannot be reached with gamma = 10
    t = Targets(
        [0.2, 0.3, 0.4, 0.8],
        [0.0, 2.0, 0.0, 0.0],
        [-0.05, 1.9, -0.05, -0.5],
        [0.05, 2.1, 0.05, 0.5],
        labels=("B", "a", "B", "e"),
        start_s=0.0,
        end_s=1.0,
    )
    cfg = SynthesisConfig(gamma=10.0, start_value=0.0, end_value=0.0)
    with pytest.raises(SynthesisInfeasibleError) as info:
        synthesize(t, cfg)
    err = info.value
    assert isinstance(err, InfeasibleError) and err.exit_code == 4
    assert "global_accel" in err.groups and "ranges" in err.groups
    assert 1 in err.target_indices and 3 not in err.target_indices
    msg = str(err)
    assert "gamma" in msg and "1 a (0.300 s)" in msg and "smallest feasible gamma" in msg
    # the reported minimum really is the threshold
    assert synthesize(t, cfg.with_(gamma=err.min_gamma * 1.001)).status == "optimal"
    with pytest.raises(InfeasibleError):
        synthesize(t, cfg.with_(gamma=err.min_gamma * 0.99))


def test_boundary_value_outside_the_first_range_at_the_same_instant_is_reported():
    t = Targets([0.0, 0.3], [1.0, 0.0], [0.8, -0.1], [1.2, 0.1], start_s=0.0, end_s=0.6)
    with pytest.raises(SynthesisInfeasibleError) as info:
        synthesize(t, SynthesisConfig(global_accel=False, gamma=None, start_value=0.0))
    assert set(info.value.groups) == {"boundary", "ranges"}
    assert info.value.target_indices == (0,)
    assert "at the start" in str(info.value)


def test_batch_collects_errors_and_matches_single_solves():
    rng = np.random.default_rng(3)
    good = []
    for _ in range(4):
        times = np.sort(rng.uniform(0.1, 0.9, 4)) + np.arange(4) * 0.05
        c = rng.uniform(-1, 1, (4, 3))
        good.append(Targets(times, c, c - 0.3, c + 0.3, start_s=0.0, end_s=1.2))
    bad = Targets([0.2, 0.3], [0.0, 2.0], [-0.01, 1.99], [0.01, 2.01], start_s=0.0, end_s=0.5)
    cfg = SynthesisConfig(gamma=300.0, start_value=0.0, end_value=0.0)
    out = synthesize_batch(good + [bad, good[0]], cfg, errors="collect")
    assert isinstance(out[4], SynthesisInfeasibleError)
    for k in range(4):
        single = synthesize(good[k], cfg)
        assert np.allclose(out[k].control_points, single.control_points, atol=1e-10)
        assert out[k].control_points.shape[1] == 3
    assert np.allclose(out[5].control_points, out[0].control_points)


def test_data_driven_gamma_is_the_percentile_of_the_curves_acceleration():
    # S = A sin(w t): |S''| = A w² |sin|, whose p-th percentile over whole periods is
    # A w² sin(p/100 * pi/2)
    a, w = 2.0, 2 * np.pi * 3.0
    t = np.arange(0, 2.0, 1 / 300)
    curves = [(t, np.column_stack((a * np.sin(w * t), 0.5 * a * np.sin(w * t + 1))))]
    g = gamma_from_curves(curves, percentile=90)
    expected = a * w**2 * np.sin(0.9 * np.pi / 2)
    assert g[0] == pytest.approx(expected, rel=0.01)
    assert g[1] == pytest.approx(0.5 * expected, rel=0.01)


def test_spline_baseline_interpolates_the_centres_with_the_boundary_conditions():
    t = Targets(
        [0.2, 0.35, 0.5, 0.8],
        [0.5, 2.0, -1.0, 0.3],
        [0, 1, -2, 0],
        [1, 3, 0, 1],
        start_s=0.0,
        end_s=1.0,
    )
    res = spline_baseline(t, SynthesisConfig(start_value=0.0, end_value=0.0))
    assert res.evaluate(t.times_s)[:, 0] == pytest.approx(t.centre[:, 0], abs=1e-10)
    assert np.abs(res.evaluate([0.0, 1.0])).max() < 1e-10
    assert np.abs(res.evaluate([0.0, 1.0], 1)).max() < 1e-8
    assert np.abs(res.evaluate([0.0, 1.0], 2)).max() < 1e-6


def test_experiment_settings_follow_table_4():
    corpus = load_corpus()
    t = Targets(
        [0.2, 0.35, 0.5],
        [0.0, 1.0, 0.0],
        [-0.2, 0.8, -0.2],
        [0.2, 1.2, 0.2],
        accel_bounds=[60.0, 60.0],
        start_s=0.0,
        end_s=0.8,
    )
    times = np.linspace(0, 0.8, 81)
    curves = {
        e.number: synthesize_experiment(e, [t], [times], gamma=400.0)[0] for e in corpus.experiments
    }
    assert np.allclose(curves[0], curves[4])  # both splines through the same centres
    assert np.allclose(curves[1], curves[7])  # constraints, same targets
    assert not np.allclose(curves[0], curves[1])
    enhanced = curves[10]
    assert (
        isinstance(enhanced, InfeasibleError)
        or np.abs(np.gradient(np.gradient(enhanced[:, 0], times), times)).max()
        < np.abs(np.gradient(np.gradient(curves[1][:, 0], times), times)).max()
    )


def test_batch_builds_the_matrices_once_per_timing(monkeypatch):
    import visemecap.toolkit.synthesis.solve as solve_mod

    calls = []
    real = solve_mod.build_structure
    monkeypatch.setattr(solve_mod, "build_structure", lambda t, c: calls.append(1) or real(t, c))
    times = np.array([0.2, 0.4, 0.6])
    same = [
        Targets(times, c, c - 0.2, c + 0.2, start_s=0.0, end_s=0.8)
        for c in np.random.default_rng(5).uniform(-1, 1, (3, 3, 7))
    ]
    other = Targets(
        times + 0.01, same[0].centre, same[0].lower, same[0].upper, start_s=0.0, end_s=0.8
    )
    out = synthesize_batch(same + [other], SynthesisConfig(gamma=400.0), solver="daqp-loop")
    assert len(calls) == 2 and all(r.control_points.shape[1] == 7 for r in out)


def test_batch_stacks_problems_of_one_pattern_and_builds_them_once(monkeypatch):
    import visemecap.toolkit.synthesis.solve as solve_mod

    stacks, singles = [], []
    real_stacked, real_single = solve_mod.build_stacked, solve_mod.build_structure
    monkeypatch.setattr(
        solve_mod, "build_stacked", lambda p, c: stacks.append(len(p)) or real_stacked(p, c)
    )
    monkeypatch.setattr(
        solve_mod, "build_structure", lambda t, c: singles.append(1) or real_single(t, c)
    )
    rng = np.random.default_rng(5)
    # four timings of one pattern (3 targets inside the domain) and one of another (4 targets)
    problems = [
        Targets(times, c, c - 0.2, c + 0.2, start_s=0.0, end_s=0.8)
        for times, c in zip(
            [np.array([0.2, 0.4, 0.6]) + d for d in (0.0, 0.01, 0.02, 0.03)],
            rng.uniform(-1, 1, (4, 3, 7)),
        )
    ] + [Targets([0.1, 0.3, 0.5, 0.7], *([np.zeros((4, 2))] * 3), start_s=0.0, end_s=0.8)]
    problems[-1] = Targets(
        problems[-1].times_s, np.zeros(4), -np.ones(4), np.ones(4), start_s=0.0, end_s=0.8
    )
    cfg = SynthesisConfig(gamma=400.0)
    out = synthesize_batch(problems, cfg)
    assert sorted(stacks) == [1, 4] and singles == []
    loop = synthesize_batch(problems, cfg, solver="daqp-loop")
    for a, b in zip(out, loop):
        assert a.control_points.shape == b.control_points.shape
        assert np.allclose(a.objective, b.objective, rtol=1e-9, atol=1e-12)
        assert np.allclose(a.control_points, b.control_points, rtol=1e-7, atol=1e-9)

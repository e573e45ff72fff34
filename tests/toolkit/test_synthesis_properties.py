"""Property tests of the synthesis QP: every constraint switched on holds, boundary
conditions are exact, ranges-only passes through the centres, gamma is monotone, a_i = 1 reaches
the top of the range."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.interpolate import BSpline

from visemecap.toolkit.synthesis import SynthesisConfig, Targets, bspline, synthesize
from visemecap.toolkit.synthesis.gamma import auto_gamma
from visemecap.toolkit.synthesis.problem import build_structure

SETTINGS = settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
GRID = 4001


@st.composite
def problems(draw, max_targets=7):
    """Random utterance: 2..7 targets 60-250 ms apart inside a padded domain, PC1-like values."""
    n = draw(st.integers(2, max_targets))
    gaps = draw(st.lists(st.floats(0.06, 0.25), min_size=n - 1, max_size=n - 1))
    t0 = draw(st.floats(0.05, 0.3))
    times = t0 + np.concatenate(([0.0], np.cumsum(gaps)))
    centre = np.array(draw(st.lists(st.floats(-2.0, 2.0), min_size=n, max_size=n)))
    below = np.array(draw(st.lists(st.floats(0.02, 0.8), min_size=n, max_size=n)))
    above = np.array(draw(st.lists(st.floats(0.02, 0.8), min_size=n, max_size=n)))
    pad = draw(st.floats(0.05, 0.4))
    return Targets(
        times, centre, centre - below, centre + above, start_s=0.0, end_s=times[-1] + pad
    )


def dense(result, derivative=0):
    t = np.linspace(*result.domain_s, GRID)
    return result.evaluate(t, derivative)[:, 0]


def min_gamma(targets, config):
    return float(auto_gamma(build_structure(targets, config), targets, config)[0])


def test_basis_matches_scipy_bspline_values_and_derivatives():
    kv = bspline.clamped_knot_vector(bspline.place_knots(np.array([0.1, 0.33, 0.5, 0.9]), 0, 1))
    n = len(kv) - 4
    x = np.linspace(0, 1, 301)
    for d in range(3):
        ref = BSpline(kv, np.eye(n), 3)
        ref = ref.derivative(d) if d else ref
        assert np.allclose(bspline.basis(kv, x, d), ref(x), rtol=0, atol=1e-9 * 10 ** (2 * d))


def test_acceleration_gram_is_the_exact_integral():
    kv = bspline.clamped_knot_vector(knots := bspline.place_knots(np.array([0.2, 0.5]), 0, 1))
    c = np.random.default_rng(1).normal(size=len(kv) - 4)
    gram = bspline.accel_gram(knots, bspline.basis(kv, knots, 2))
    t = np.linspace(0, 1, 200001)
    s2 = BSpline(kv, c, 3).derivative(2)(t)
    assert c @ gram @ c == pytest.approx(np.trapezoid(s2**2, t), rel=1e-8)


@SETTINGS
@given(
    problems(),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.floats(1.05, 3.0),
    st.lists(st.floats(-1, 1), min_size=7, max_size=7),
)
def test_every_constraint_switched_on_holds(targets, zero_accel, local, boundary, slack, a):
    n = targets.n_targets
    base = SynthesisConfig(
        boundary=boundary,
        zero_accel=zero_accel,
        global_accel=False,
        gamma=None,
        start_value=0.0,
        end_value=0.0,
    )
    free = synthesize(targets, base)
    lam = None
    if local:  # local limits at 80-150% of what the free curve uses on each segment
        acc = np.abs(free.evaluate(np.linspace(*free.domain_s, GRID), 2)[:, 0])
        tt = np.linspace(*free.domain_s, GRID)
        lam = (
            np.array(
                [
                    acc[(tt >= targets.times_s[i]) & (tt <= targets.times_s[i + 1])].max()
                    for i in range(n - 1)
                ]
            )
            * 1.5
        )
    targets = Targets(
        targets.times_s,
        targets.centre,
        targets.lower,
        targets.upper,
        a=np.array(a[:n]),
        accel_bounds=lam,
        start_s=targets.start_s,
        end_s=targets.end_s,
    )
    cfg = base.with_(local_accel=local, global_accel=True, gamma="auto")
    gamma = min_gamma(targets, cfg) * slack
    res = synthesize(targets, cfg.with_(gamma=gamma))
    assert res.status == "optimal"
    t = np.linspace(*res.domain_s, GRID)
    acc = res.evaluate(t, 2)[:, 0]
    s_t = res.evaluate(targets.times_s)[:, 0]
    assert np.all(s_t >= targets.lower[:, 0] - 1e-8) and np.all(s_t <= targets.upper[:, 0] + 1e-8)
    # Tolerance 1e-8 relative to the problem's own acceleration scale: what the unconstrained
    # curve needs, or the bounds' range over the squared duration (when a flat curve is
    # feasible gamma is 0, and the solver's ~1e-8 residual is measured against that scale).
    span = float(np.ptp(np.r_[targets.lower[:, 0], targets.upper[:, 0]]))
    duration = targets.end_s - targets.start_s
    scale = max(1.0, float(np.abs(free.evaluate(t, 2)).max()), span / duration**2)
    assert np.abs(acc).max() <= gamma * (1 + 1e-8) + 1e-8 * scale
    if local:
        for i in range(n - 1):
            seg = (t >= targets.times_s[i]) & (t <= targets.times_s[i + 1])
            assert np.abs(acc[seg]).max() <= lam[i] * (1 + 1e-8) + 1e-8
    if zero_accel:
        assert np.abs(res.evaluate(targets.times_s, 2)).max() <= 1e-7 * max(1.0, gamma)
    if boundary:
        ends = np.array(res.domain_s)
        assert np.abs(res.evaluate(ends)).max() <= 1e-9
        assert np.abs(res.evaluate(ends, 1)).max() <= 1e-8
        assert np.abs(res.evaluate(ends, 2)).max() <= 1e-7 * max(1.0, gamma)


@SETTINGS
@given(problems(), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_boundary_values_and_derivatives_are_exact(targets, start, end):
    res = synthesize(targets, SynthesisConfig(gamma="auto", start_value=start, end_value=end))
    t0, t1 = res.domain_s
    assert res.evaluate([t0])[0, 0] == pytest.approx(start, abs=1e-10)
    assert res.evaluate([t1])[0, 0] == pytest.approx(end, abs=1e-10)
    scale = np.abs(dense(res, 2)).max() + 1.0
    for d in (1, 2):
        assert np.abs(res.evaluate([t0, t1], d)).max() <= 1e-10 * scale * 10**d
    # outside the domain the face is at rest at the boundary value
    assert res.evaluate([t0 - 1.0, t1 + 1.0])[:, 0] == pytest.approx([start, end], abs=1e-10)


@SETTINGS
@given(problems())
def test_ranges_only_with_loose_gamma_passes_through_the_centres(targets):
    res = synthesize(targets, SynthesisConfig(gamma=1e9, start_value=0.0, end_value=0.0))
    span = max(1.0, np.ptp(np.append(targets.centre[:, 0], 0.0)))
    # mu∫S''² pulls the curve off the centres by at most 0.1 % of the values' span
    assert np.abs(res.evaluate(targets.times_s)[:, 0] - targets.centre[:, 0]).max() <= 1e-3 * span


@SETTINGS
@given(problems(), st.floats(1.0, 2.0), st.floats(0.3, 0.99))
def test_lowering_gamma_never_increases_the_largest_acceleration(targets, over, ratio):
    cfg = SynthesisConfig(start_value=0.0, end_value=0.0)
    g_min = min_gamma(targets, cfg)
    free = synthesize(targets, cfg.with_(global_accel=False, gamma=None))
    g_hi = max(g_min * 1.001, np.abs(dense(free, 2)).max() * over)
    g_lo = max(g_min * 1.001, g_hi * ratio)
    a_hi = np.abs(dense(synthesize(targets, cfg.with_(gamma=g_hi)), 2)).max()
    a_lo = np.abs(dense(synthesize(targets, cfg.with_(gamma=g_lo)), 2)).max()
    assert a_lo <= a_hi * (1 + 1e-9) + 1e-9


@SETTINGS
@given(problems())
def test_full_overarticulation_moves_the_curve_to_the_top_of_each_range(targets):
    up = Targets(
        targets.times_s,
        targets.centre,
        targets.lower,
        targets.upper,
        a=np.ones(targets.n_targets),
        start_s=targets.start_s,
        end_s=targets.end_s,
    )
    down = Targets(
        targets.times_s,
        targets.centre,
        targets.lower,
        targets.upper,
        a=-np.ones(targets.n_targets),
        start_s=targets.start_s,
        end_s=targets.end_s,
    )
    cfg = SynthesisConfig(gamma=1e9, start_value=0.0, end_value=0.0)
    span = max(1.0, np.ptp(np.concatenate((targets.lower[:, 0], targets.upper[:, 0], [0.0]))))
    s_up = synthesize(up, cfg).evaluate(targets.times_s)[:, 0]
    s_down = synthesize(down, cfg).evaluate(targets.times_s)[:, 0]
    assert np.abs(s_up - targets.upper[:, 0]).max() <= 1e-3 * span
    assert np.abs(s_down - targets.lower[:, 0]).max() <= 1e-3 * span

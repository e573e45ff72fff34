"""The zero-velocity variant of Eq. 2.7 (S'(t_i) = 0 at every target) against an independent
solution: the KKT system of the equality-constrained least squares, with the basis functions
and their derivatives taken from SciPy's B-splines rather than the synthesis engine's."""

import numpy as np
from scipy.interpolate import BSpline

from visemecap.toolkit.evaluation.experiments import EvaluationSettings
from visemecap.toolkit.evaluation.solver import solve_take, zero_velocity_structure
from visemecap.toolkit.synthesis.model import SynthesisConfig, Targets

TIMES = np.array([0.3, 0.55, 0.9])
CENTRE = np.array([1.0, -0.5, 0.8])
START, END = 0.1, 1.2
REST = 0.2  # boundary value at both ends


def _config(**kw):
    return SynthesisConfig(
        ranges=False,
        global_accel=False,
        zero_accel=False,
        gamma=None,
        start_value=REST,
        end_value=REST,
        **kw,
    )


def _targets():
    c = CENTRE[:, None]
    return Targets(TIMES, c, c - 10, c + 10, start_s=START, end_s=END)


def _scipy_rows(kv, x, nu):
    """(len(x), n_ctrl) values of the nu-th derivative of every basis function (SciPy)."""
    n = len(kv) - 4
    return np.column_stack(
        [
            BSpline(kv, np.eye(n)[j], 3).derivative(nu)(x)
            if nu
            else BSpline(kv, np.eye(n)[j], 3)(x)
            for j in range(n)
        ]
    )


def test_zero_velocity_solution_is_the_kkt_solution_with_scipy_bases():
    targets, config = _targets(), _config()
    st = zero_velocity_structure(targets, config)
    curves = solve_take(
        None, None, targets, config, np.array([np.inf]), np.array([START]), zero_velocity=True
    )
    assert curves.status == ["ok"]

    kv = st.knot_vector
    ends = np.array([START, END])
    b = _scipy_rows(kv, TIMES, 0)
    # equalities: S, S', S'' at both ends (Table 1) and S'(t_i) = 0 at every target
    e = np.vstack(
        [
            _scipy_rows(kv, ends, 0),
            _scipy_rows(kv, ends, 1),
            _scipy_rows(kv, ends, 2),
            _scipy_rows(kv, TIMES, 1),
        ]
    )
    rhs = np.concatenate([[REST, REST], np.zeros(4), np.zeros(len(TIMES))])
    # objective sum (S(t_i) - V_i)^2 + mu c'Pc, P from the engine's Gram (the smoothness term)
    h = 2 * (b.T @ b + config.mu * st.gram)
    n, m = h.shape[0], e.shape[0]
    kkt = np.block([[h, e.T], [e, np.zeros((m, m))]])
    sol = np.linalg.lstsq(kkt, np.concatenate([2 * b.T @ CENTRE, rhs]), rcond=None)[0]
    c_ref = sol[:n]

    at = np.linspace(START, END, 57)
    got = solve_take(
        None, None, targets, config, np.array([np.inf]), at, zero_velocity=True
    ).values[:, 0]
    np.testing.assert_allclose(got, BSpline(kv, c_ref, 3)(at), atol=1e-8)
    # by hand: the curve has a turning point at every target (S' = 0 there), not S'' = 0
    spline = BSpline(kv, c_ref, 3)
    np.testing.assert_allclose(spline.derivative(1)(TIMES), 0.0, atol=1e-8)
    assert np.all(np.abs(spline.derivative(2)(TIMES)) > 1.0)
    # and it rests at REST at both ends
    np.testing.assert_allclose(spline(ends), REST, atol=1e-9)


def test_only_the_zero_velocity_variant_stops_at_the_targets():
    """Velocity at the targets (central differences, 0.1 ms) under the three settings: zero
    only with zero velocity; as printed (S'' = 0) and off the curve passes through moving."""
    targets, eps = _targets(), 1e-4
    at = np.concatenate([TIMES - eps, TIMES + eps])
    speed = {}
    for name, zero_accel, zv in (
        ("as-printed", True, False),
        ("zero-velocity", False, True),
        ("off", False, False),
    ):
        cfg = _config().with_(zero_accel=zero_accel)
        v = solve_take(None, None, targets, cfg, np.array([np.inf]), at, zero_velocity=zv).values
        speed[name] = np.abs(v[3:, 0] - v[:3, 0]) / (2 * eps)
    assert speed["zero-velocity"].max() < 1e-3
    assert speed["as-printed"].max() > 0.5 and speed["off"].max() > 0.5, speed


def test_settings_name_the_zero_velocity_variant():
    s = EvaluationSettings(target_accel="zero-velocity")
    assert s.zero_velocity and not s.zero_accel
    assert "S'(t_i) = 0" in s.describe()["target_accel"]
    assert EvaluationSettings().zero_accel

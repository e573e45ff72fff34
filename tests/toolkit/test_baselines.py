"""Baselines beyond Table 4 against hand-computed cases and against a model they must recover."""

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from visemecap.toolkit.evaluation import baselines as bl


def _hermite(y0, y1, m0, m1, h, s):
    """Cubic Hermite segment of length h at s in [0, h]."""
    u = s / h
    return (
        (2 * u**3 - 3 * u**2 + 1) * y0
        + (u**3 - 2 * u**2 + u) * h * m0
        + (-2 * u**3 + 3 * u**2) * y1
        + (u**3 - u**2) * h * m1
    )


def test_interpolating_spline_through_three_points_by_hand():
    x = np.array([0.0, 0.3, 1.0])
    y = np.array([1.0, 3.0, -2.0])
    h0, h1 = np.diff(x)
    # clamped ends (slope 0); the middle slope from S'' continuous at x1:
    # m1 (4/h0 + 4/h1) = 6 (y1 - y0)/h0² + 6 (y2 - y1)/h1²
    m1 = (6 * (y[1] - y[0]) / h0**2 + 6 * (y[2] - y[1]) / h1**2) / (4 / h0 + 4 / h1)
    at = np.array([0.0, 0.1, 0.2, 0.3, 0.55, 0.9, 1.0])
    expect = np.where(
        at <= x[1],
        _hermite(y[0], y[1], 0.0, m1, h0, at),
        _hermite(y[1], y[2], m1, 0.0, h1, at - x[1]),
    )
    np.testing.assert_allclose(bl.interpolating_spline(x, y, at), expect, rtol=1e-12, atol=1e-12)


def test_dominance_blend_of_two_segments_by_hand():
    # segments at 0 and 1 s, targets 2 and -1, alpha 1 and 3, theta before 4 / after 2, c = 1
    at = np.array([-0.5, 0.0, 0.5, 1.0, 2.0])
    t = np.array([0.0, 1.0])
    f = bl.dominance_blend(
        at,
        t,
        np.array([2.0, -1.0]),
        np.array([1.0, 3.0]),
        np.array([4.0, 4.0]),
        np.array([2.0, 2.0]),
        np.array([1.0, 1.0]),
    )
    expect = []
    for s in at:
        d1 = 1.0 * np.exp(-(4.0 if s < 0 else 2.0) * abs(s))
        d2 = 3.0 * np.exp(-(4.0 if s < 1 else 2.0) * abs(s - 1))
        expect.append((2 * d1 - d2) / (d1 + d2))
    np.testing.assert_allclose(f, expect, rtol=1e-12)
    # midway with equal dominance the blend is the mean of the targets
    mid = bl.dominance_blend(
        np.array([0.5]),
        t,
        np.array([2.0, -1.0]),
        np.ones(2),
        np.full(2, 3.0),
        np.full(2, 3.0),
        np.full(2, 1.5),
    )
    assert mid[0] == pytest.approx(0.5, abs=1e-12)


def test_critically_damped_interpolant_solves_its_ode():
    omega, start = 30.0, 0.5
    switch = np.array([0.1, 0.25, 0.6])
    targets = np.array([2.0, -1.0, 0.5])
    at = np.linspace(0, 1, 401)
    x = bl.critically_damped(at, switch, targets, start, omega)

    def u(t):
        k = np.searchsorted(switch, t, side="right")
        return start if k == 0 else targets[k - 1]

    sol = solve_ivp(
        lambda t, s: [s[1], omega**2 * (u(t) - s[0]) - 2 * omega * s[1]],
        (0, 1),
        [start, 0.0],
        t_eval=at,
        rtol=1e-10,
        atol=1e-12,
        max_step=1e-3,
    )
    np.testing.assert_allclose(x, sol.y[0], atol=1e-5)
    # one step by hand: x = u1 - (u1 - u0)(1 + w t) e^{-w t}
    tau = at[at > 0.1][:5] - 0.1
    np.testing.assert_allclose(
        bl.critically_damped(tau + 0.1, switch[:1], targets[:1], start, omega),
        2.0 - 1.5 * (1 + omega * tau) * np.exp(-omega * tau),
        rtol=1e-12,
    )


TRUTH = {  # T, log alpha, log theta before, log theta after, c
    "a": (3.0, 0.0, np.log(25.0), np.log(15.0), 1.2),
    "B": (-2.0, 0.7, np.log(40.0), np.log(30.0), 1.0),
    "D": (0.5, -0.3, np.log(20.0), np.log(20.0), 1.5),
    bl.REST: (0.0, 0.0, np.log(8.0), np.log(8.0), 1.0),
}


def test_dominance_fit_recovers_a_known_speaker():
    """Curves made by the dominance model itself are fitted back to their parameters."""
    takes = _known_speaker_takes(n_takes=8, seed=3, noise=0.0)
    truth, times = TRUTH, takes[0].times_s
    fit = bl._fit_dominance(takes, (0,), np.zeros(7), bl._viseme_key, rest=True)
    assert fit.rms[0] < 1e-3
    # the fitted curve of a new execution matches the truth
    inst = np.array([0.45, 0.82, 1.0, 1.35, 1.62])
    seg_t = np.concatenate([[times[0]], inst, [times[-1]]])
    keys = (bl.REST, "D", "a", "B", "a", "D", bl.REST)
    q = np.array([truth[k] for k in keys])
    p = fit.params[[fit.keys[k] for k in keys], 0]
    args = lambda q: (q[:, 0], np.exp(q[:, 1]), np.exp(q[:, 2]), np.exp(q[:, 3]), q[:, 4])  # noqa: E731
    np.testing.assert_allclose(
        bl.dominance_blend(times, seg_t, *args(p)),
        bl.dominance_blend(times, seg_t, *args(q)),
        atol=5e-3,
    )
    assert fit.params[fit.keys["a"], 0, 0] == pytest.approx(3.0, abs=0.05)
    assert fit.params[fit.keys["B"], 0, 0] == pytest.approx(-2.0, abs=0.05)


def test_baseline_table_is_numbered_after_table_4():
    rows = bl.load_baselines()
    assert [b.number for b in rows] == list(range(16, 25))
    assert {b.method for b in rows} == set(bl.METHODS)
    assert [b.viseme_type for b in rows if b.method == "interpolating-spline"] == [
        "static",
        "coarticulated1",
        "coarticulated2",
        "coarticulated3",
    ]


def _known_speaker_takes(n_takes=6, seed=5, noise=0.05):
    """Takes of a dominance speaker (:data:`TRUTH`) with the rest at both ends and a repeated
    vowel (so one key appears twice in a take: its Jacobian entries are sums), plus Gaussian
    articulatory noise of SD ``noise``."""
    rng = np.random.default_rng(seed)
    times = np.arange(0, 2.4, 1 / 300)
    seq = ("D", "a", "B", "a", "D")
    q = np.array([TRUTH[k] for k in (bl.REST, *seq, bl.REST)])
    takes = []
    for r in range(n_takes):
        inst = np.array([0.5, 0.8, 1.05, 1.3, 1.6]) + rng.normal(0, 0.02, 5)
        seg_t = np.concatenate([[times[0]], inst, [times[-1]]])
        y = bl.dominance_blend(
            times, seg_t, q[:, 0], np.exp(q[:, 1]), np.exp(q[:, 2]), np.exp(q[:, 3]), q[:, 4]
        )
        if noise:
            y = y + rng.normal(0, noise, y.shape)
        takes.append(
            SimpleNamespace(
                take_id=f"t{r}",
                item="aBa",
                sequence=seq,
                times_s=times,
                pcs=y[:, None],
                instants_s=inst,
            )
        )
    return takes


def _old_dense_jacobian(stacks, n_keys, free, parts):
    """The Jacobian as the first implementation assembled it: np.add.at into a dense
    (rows, n_keys * 5) array, then the free columns."""
    blocks = []
    for (_ts, _ys, _seg, idx), part in zip(stacks, parts):
        b, n, k, _ = part.shape
        jac = np.zeros((b * n, n_keys * 5))
        rows = np.repeat(np.arange(b * n), k)
        cols = np.repeat(idx, n, axis=0).reshape(b * n * k) * 5
        for q in range(5):
            np.add.at(jac, (rows, cols + q), part[..., q].reshape(-1))
        blocks.append(jac)
    return np.vstack(blocks)[:, free.ravel()]


def test_dominance_jacobian_matches_the_old_assembly_and_finite_differences():
    takes = _known_speaker_takes()
    keys, free, stacks = bl._dominance_stacks(takes, bl._viseme_key, rest=True)
    pattern = bl._JacobianPattern(stacks, len(keys), free)
    rng = np.random.default_rng(0)
    p = np.tile(bl._DOM_INIT, (len(keys), 1)) + rng.normal(0, 0.2, (len(keys), 5))
    p[:, 0] = rng.normal(0, 2, len(keys))
    parts = [bl._blend_partials(ts, seg, p[idx])[1] for ts, _ys, seg, idx in stacks]
    sparse = pattern.matrix(parts, sparse=True)
    old = _old_dense_jacobian(stacks, len(keys), free, parts)
    np.testing.assert_allclose(sparse.toarray(), old, rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(pattern.matrix(parts, sparse=False), sparse.toarray())

    # and the analytic partials against central differences of the residual
    def unpack(x):
        q = p.copy()
        q[free] = x
        return q

    residuals, jacobian = bl._dominance_problem(stacks, pattern, unpack, 0, True)
    x = p[free]
    h = 1e-6
    fd = np.column_stack(
        [(residuals(x + h * e) - residuals(x - h * e)) / (2 * h) for e in np.eye(len(x))]
    )
    np.testing.assert_allclose(jacobian(x).toarray(), fd, rtol=1e-5, atol=1e-7)


def test_sparse_dominance_fit_gives_the_dense_fit():
    """The sparse Jacobian holds the same entries as the dense one (above), so only the
    summation order of the solver's products differs. The fit stops on its evaluation budget
    in a flat valley (here as on the simulated corpora), so that rounding moves the stopping
    point along the valley: the parameters are not equal to many digits, the fit is. Stated
    tolerances: RMS within 1e-4 (relative), fitted curves within 2 % of the noise SD (0.05)."""
    takes = _known_speaker_takes()
    fits = {
        s: bl._fit_dominance(takes, (0,), np.zeros(7), bl._viseme_key, True, sparse_jacobian=s)
        for s in (True, False)
    }
    np.testing.assert_allclose(fits[True].rms, fits[False].rms, rtol=1e-4)
    assert 0.045 < fits[True].rms[0] < 0.055  # the noise level: a fit, not a failure

    def curves(fit):
        out = []
        for t in takes:
            seg_t, seg_k = bl._segments(t, True, bl._viseme_key)
            q = fit.params[[fit.keys[k] for k in seg_k], 0]
            e = np.exp
            out.append(
                bl.dominance_blend(
                    t.times_s, seg_t, q[:, 0], e(q[:, 1]), e(q[:, 2]), e(q[:, 3]), q[:, 4]
                )
            )
        return np.array(out)

    assert np.abs(curves(fits[True]) - curves(fits[False])).max() < 0.02 * 0.05

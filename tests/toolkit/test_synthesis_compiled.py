"""The compiled stacked path of the synthesis solver against the NumPy one it replaced
(:mod:`tests.toolkit.numpy_stacked`) and against the exact optimum.

* the compiled timing matrices: the same basis bits as :func:`toolkit.synthesis.bspline.basis`,
  the Gram matrix and Hessian to rounding;
* the compiled certified steps against the NumPy ones and daqp on random QPs (infeasible and
  dependent working sets never certified);
* ``synthesize_batch`` on the benchmark's kinds of problems (``benchmarks/synth.py``: the
  synthetic speaker's VCV items and words at 100 and 200 spm, its six constraint variants),
  plus infeasible ones and targets at the domain ends: the same statuses as the NumPy path,
  objectives within 1e-9 relative, control points within 1e-6 of the curves' scale; and on
  problems of several PCs each (the same number, or 1 to 4);
* an exact check: the KKT system of the active set, solved in rational arithmetic
  (``fractions``), is feasible with multipliers of the right signs, and our objective is
  within 1e-10 of its exact objective.
"""

from fractions import Fraction

import daqp
import numpy as np
import pytest

from tests.toolkit.numpy_stacked import numpy_solve_stacked, numpy_stacked_path
from visemecap.corpus import load_corpus, parse_viseme_notation
from visemecap.simulators.speaker import SyntheticSpeaker
from visemecap.toolkit.synthesis import (
    SynthesisConfig,
    Targets,
    active_set,
    bspline,
    gamma_from_curves,
    loops,
    synthesize_batch,
)
from visemecap.toolkit.synthesis.column_qp import DAQP_SETTINGS
from visemecap.toolkit.synthesis.gamma import acceleration, auto_gamma
from visemecap.toolkit.synthesis.problem import build_columns, build_structure, row_bounds
from visemecap.toolkit.synthesis.solve import _numeric_gamma

from .test_synthesis_batched import random_qps

OBJ_RTOL = 1e-9  # the same optimum: objectives of the two paths
X_TOL = 1e-6  # control points, relative to the largest |control point| of the curve (the
# objective is flat along some directions at mu = 1e-6, where rounding moves x most)


def test_compiled_timing_matrices_are_the_numpy_ones():
    rng = np.random.default_rng(3)
    for trial in range(40):
        n, kpg, b = int(rng.integers(1, 8)), int(rng.integers(1, 4)), 5
        t = np.sort(rng.uniform(0.1, 2.0, (b, n)), axis=1) + np.arange(n) * 0.01
        open_start = trial % 2 == 0
        start = np.zeros((b, 1)) if open_start else t[:, :1]
        inner = t if open_start else t[:, 1:]
        knots = bspline.knots_from_breakpoints(np.hstack((start, inner, np.full((b, 1), 2.2))), kpg)
        kv = bspline.clamped_knot_vector(knots)
        at_knot = (np.arange(n) + int(open_start)) * (kpg + 1)
        n_knots, n_ctrl = knots.shape[1], kv.shape[1] - 4
        h3, mu = rng.uniform(1e-3, 0.1, b), rng.uniform(1e-7, 1e-5, b)
        b_t, d2_k = np.empty((b, n, n_ctrl)), np.empty((b, n_knots, n_ctrl))
        gram, hess = np.empty((b, n_ctrl, n_ctrl)), np.empty((b, n_ctrl, n_ctrl))
        loops.timing_matrices(kv, knots, at_knot, h3, mu, b_t, d2_k, gram, hess)
        ref_b, ref_d2 = bspline.basis(kv, t), bspline.basis(kv, knots, 2)
        ref_gram = h3[:, None, None] * bspline.accel_gram(knots, ref_d2)
        ref_hess = 2.0 * (np.swapaxes(ref_b, 1, 2) @ ref_b + mu[:, None, None] * ref_gram)
        np.testing.assert_array_equal(b_t, ref_b)
        np.testing.assert_array_equal(d2_k, ref_d2)
        np.testing.assert_allclose(gram, ref_gram, rtol=0, atol=1e-14 * np.abs(ref_gram).max())
        np.testing.assert_allclose(hess, ref_hess, rtol=0, atol=1e-14 * np.abs(ref_hess).max())


@pytest.mark.parametrize("seed", range(4))
def test_compiled_steps_reach_the_numpy_steps_and_daqps_optimum(seed):
    rng = np.random.default_rng(seed)
    hess, rows, f, lower, upper = random_qps(rng, 200, width=1.0)
    lower[:20, 0], upper[:20, 0] = 1.0, -1.0  # empty ranges: infeasible columns
    fac = active_set.factors(hess, rows)
    y, certified, _ = active_set.solve_stacked(fac, np.zeros(200, np.int64), f, lower, upper)
    y_np, certified_np, _ = numpy_solve_stacked(fac, rows[None], f, lower, upper)
    assert not certified[:20].any() and not certified_np[:20].any()
    # (the two take the same steps until a working set holds more rows than unknowns: then
    # each solves a singular system its own way, and the paths part)
    assert certified.sum() > 0.8 * 180
    obj = lambda v, j: 0.5 * v @ hess @ v + f[j] @ v  # noqa: E731
    for j in np.flatnonzero(certified):
        ref, _, flag, _ = daqp.solve(hess, f[j], rows, upper[j], lower[j], **DAQP_SETTINGS)
        assert flag == 1
        assert obj(y[j], j) == pytest.approx(obj(ref, j), rel=1e-10, abs=1e-12)
        if certified_np[j]:
            assert obj(y[j], j) == pytest.approx(obj(y_np[j], j), rel=1e-12, abs=1e-13)
        g = rows @ y[j]
        assert np.all(g <= upper[j] + 1e-10) and np.all(g >= lower[j] - 1e-10)


def test_a_dependent_working_set_is_left_to_daqp():
    """Two copies of one row, the only bounded rows of the first 30 columns: a column whose
    unconstrained minimiser violates it has both in its working set, an exactly singular
    system (zero pivot), and is not certified; the columns certified are daqp's optimum."""
    rng = np.random.default_rng(5)
    hess, rows, f, lower, upper = random_qps(rng, 60, width=0.2)
    rows[1] = rows[0]
    lower[:, 1], upper[:, 1] = lower[:, 0], upper[:, 0]
    lower[:30, 2:], upper[:30, 2:] = -np.inf, np.inf
    fac = active_set.factors(hess, rows)
    y, certified, _ = active_set.solve_stacked(fac, np.zeros(60, np.int64), f, lower, upper)
    g0 = -f @ fac.w[0][0]  # row 0 at the unconstrained minimiser
    violated = (g0 > upper[:, 0] + 1e-9) | (g0 < lower[:, 0] - 1e-9)
    violated[30:] = False
    assert violated.sum() >= 10 and not certified[violated].any()
    assert certified[~violated].sum() >= 5
    for j in np.flatnonzero(certified):
        ref, _, flag, _ = daqp.solve(hess, f[j], rows, upper[j], lower[j], **DAQP_SETTINGS)
        assert flag == 1 and np.allclose(y[j], ref, rtol=1e-7, atol=1e-8)


def _speaker_problems():
    """The benchmark's kinds of problems (benchmarks/synth.py), smaller: 3 VCV items and 2
    words at 100 and 200 spm, 2 executions each, the six constraint variants; plus per speed
    one infeasible problem (gamma a tenth of its smallest feasible value) and two with a target
    at a domain end (start at the first target, end at the last)."""
    corpus = load_corpus()
    speaker = SyntheticSpeaker("female", seed=0)
    rng = np.random.default_rng(0)
    problems, configs = [], []
    for speed in corpus.speeds_spm:
        plans = [speaker.vcv_plan(item, speed, r) for item in corpus.vcv_items[:3] for r in (0, 1)]
        for word in corpus.words[:2]:
            seq = parse_viseme_notation(word.text, corpus)
            plans += [speaker.word_plan(seq, speed, r) for r in (0, 1)]
        utts = speaker.speak_many(plans)
        gamma = float(gamma_from_curves([(u.times_s, u.pcs[:, 0]) for u in utts])[0])
        for first in range(0, len(utts), 2):
            execs = utts[first : first + 2]
            produced = np.array([u.produced_pc[:, 0] for u in execs])
            centre, lower, upper = produced.mean(0), produced.min(0), produced.max(0)
            for u in execs:
                acc = np.abs(acceleration(u.times_s, u.pcs[:, 0]))
                seg = np.array(
                    [
                        acc[(u.times_s >= a) & (u.times_s <= b)].max(initial=0.0)
                        for a, b in zip(u.instants_s[:-1], u.instants_s[1:])
                    ]
                )
                tg = Targets(
                    u.instants_s,
                    centre,
                    lower,
                    upper,
                    accel_bounds=seg,
                    start_s=0.0,
                    end_s=float(u.times_s[-1]),
                )
                base = SynthesisConfig(
                    gamma=gamma, start_value=float(u.pcs[0, 0]), end_value=float(u.pcs[-1, 0])
                )
                weighted = Targets(
                    tg.times_s,
                    centre,
                    lower,
                    upper,
                    a=rng.uniform(-1, 1, tg.n_targets),
                    accel_bounds=seg,
                    start_s=0.0,
                    end_s=tg.end_s,
                )
                auto = base.with_(gamma="auto")
                g_min = float(auto_gamma(build_structure(tg, auto), tg, auto)[0])
                for t, c in (
                    (tg, base),
                    (tg, base.with_(local_accel=True)),
                    (tg, base.with_(zero_accel=False)),
                    (tg, base.with_(global_accel=False, gamma=None)),
                    (weighted, base),
                    (tg, base.with_(gamma=g_min * 1.02)),
                ):
                    problems.append(t)
                    configs.append(c)
        u = utts[0]
        t, v = u.instants_s, u.produced_pc[:, 0]
        tg = Targets(t, v, v - 0.1, v + 0.1, start_s=0.0, end_s=float(u.times_s[-1]))
        problems.append(tg)
        configs.append(SynthesisConfig(gamma=gamma / 10))
        for start, end in ((t[0], float(u.times_s[-1])), (0.0, t[-1])):
            problems.append(Targets(t, tg.centre, tg.lower, tg.upper, start_s=start, end_s=end))
            configs.append(SynthesisConfig(gamma=gamma))
    return problems, configs


@pytest.fixture(scope="module")
def speaker_problems():
    return _speaker_problems()


def test_compiled_path_reaches_the_numpy_paths_optimum_on_the_benchmarks_problems(
    speaker_problems,
):
    problems, configs = speaker_problems
    ours = synthesize_batch(problems, configs=configs, errors="collect")
    with numpy_stacked_path():
        before = synthesize_batch(problems, configs=configs, errors="collect")
    n_infeasible = n_checked = 0
    for a, b in zip(ours, before):
        assert isinstance(a, Exception) == isinstance(b, Exception)
        if isinstance(a, Exception):
            n_infeasible += 1
            assert str(a) == str(b)  # the same diagnosis
            continue
        n_checked += 1
        assert a.status == b.status == "optimal" and a.solver == b.solver
        assert a.objective[0] == pytest.approx(b.objective[0], rel=OBJ_RTOL, abs=1e-15)
        scale = np.abs(b.control_points).max()
        np.testing.assert_allclose(a.control_points, b.control_points, rtol=0, atol=X_TOL * scale)
        np.testing.assert_array_equal(a.knots, b.knots)
        for name in ("gamma", "start_value", "end_value"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert n_infeasible >= 2 and n_checked >= 100


def _exact_kkt(targets, config, x):
    """The exact optimum of ``targets``' QP (its float64 matrices taken as exact data) for the
    active set of ``x``: the KKT system in rational arithmetic. Returns (objective, worst row
    violation, multipliers of the right sign) of that exact point."""
    st = build_structure(targets, config)
    cols = build_columns(st, targets, config, _numeric_gamma(targets, config))
    lo, hi = (v[:, 0] for v in row_bounds(st, cols))
    a, norm = st.ineq_rows, np.linalg.norm(st.ineq_rows, axis=1)
    ax = a @ x
    with np.errstate(invalid="ignore"):  # (inf - inf at free rows: not at a bound)
        at_hi = np.abs(ax - hi) <= 1e-9 * np.maximum(1, np.abs(hi)) * norm
        at_lo = np.abs(ax - lo) <= 1e-9 * np.maximum(1, np.abs(lo)) * norm
    at_hi &= np.isfinite(hi)
    at_lo &= np.isfinite(lo) & ~at_hi
    act = [j for j in np.flatnonzero(at_hi | at_lo) if st.kept[j]]
    n, q = len(x), Fraction
    rows = [[q(v) for v in r] for r in st.eq_rows] + [[q(v) for v in a[j]] for j in act]
    rhs = [q(v) for v in cols.eq_rhs[:, 0]] + [q(hi[j] if at_hi[j] else lo[j]) for j in act]
    lin = -2.0 * st.b_targets.T @ cols.goal[:, 0]
    size = n + len(rows)
    kkt = [[q(0)] * (size + 1) for _ in range(size)]
    for i in range(n):
        kkt[i][:n] = [q(v) for v in st.hessian[i]]
        kkt[i][size] = -q(lin[i])
    for k, row in enumerate(rows):
        kkt[n + k][:n] = row
        kkt[n + k][size] = rhs[k]
        for i in range(n):
            kkt[i][n + k] = row[i]
    for col in range(size):  # Gaussian elimination, exact
        piv = next(i for i in range(col, size) if kkt[i][col] != 0)
        kkt[col], kkt[piv] = kkt[piv], kkt[col]
        for i in range(col + 1, size):
            if kkt[i][col] != 0:
                r = kkt[i][col] / kkt[col][col]
                kkt[i] = [u - r * v for u, v in zip(kkt[i], kkt[col])]
    sol = [q(0)] * size
    for i in range(size - 1, -1, -1):
        s = kkt[i][size] - sum(kkt[i][j] * sol[j] for j in range(i + 1, size))
        sol[i] = s / kkt[i][i]
    xe, lam = sol[:n], sol[n + len(st.eq_rows) :]
    fit = sum(
        (sum(q(b) * v for b, v in zip(row, xe)) - q(g)) ** 2
        for row, g in zip(st.b_targets, cols.goal[:, 0])
    )
    smooth = q(config.mu) * sum(
        xe[i] * sum(q(st.gram[i, j]) * xe[j] for j in range(n)) for i in range(n)
    )
    worst = q(-1)
    for j in range(len(a)):
        s = sum(q(v) * w for v, w in zip(a[j], xe))
        if np.isfinite(hi[j]):
            worst = max(worst, (s - q(hi[j])) / q(norm[j]))
        if np.isfinite(lo[j]):
            worst = max(worst, (q(lo[j]) - s) / q(norm[j]))
    signs = all((v >= 0) if at_hi[j] else (v <= 0) for v, j in zip(lam, act))
    return fit + smooth, float(worst), signs


def test_stacked_optimum_is_the_exact_kkt_point(speaker_problems):
    """On the benchmark's VCV problems with the most active-set steps (many active
    constraints: tight gamma, local limits, ranges) and those with a target at a domain end:
    the exact KKT point of our active set is feasible and has multipliers of the right sign
    (so it is the exact optimum), and our objective is within 1e-10 of it."""
    problems, configs = speaker_problems
    ours = synthesize_batch(problems, configs=configs, errors="collect")
    # (VCV items: 21 control points; the exact elimination of the words' larger systems takes
    # seconds each)
    feasible = [
        i for i, r in enumerate(ours) if not isinstance(r, Exception) and problems[i].n_targets <= 5
    ]
    most_steps = sorted(feasible, key=lambda i: -ours[i].iterations[0])[:4]
    assert ours[most_steps[-1]].iterations[0] >= 3
    for i in most_steps + feasible[-1:]:
        r = ours[i]
        exact, worst, signs = _exact_kkt(problems[i], configs[i], r.control_points[:, 0])
        assert worst <= 0 and signs
        assert abs(Fraction(r.objective[0]) / exact - 1) <= 1e-10


@pytest.mark.parametrize("mixed", [False, True])
def test_several_pcs_per_problem_as_on_the_numpy_path(mixed):
    """Problems of 3 PCs each (the results' arrays as views of one call) or of 1 to 4 PCs (one
    slice per problem): the same statuses, per-PC objectives, control points and settings as
    the NumPy path, and the same infeasible problems."""
    rng = np.random.default_rng(1)
    probs = []
    for i in range(24):
        p = 1 + i % 4 if mixed else 3
        t = np.sort(rng.uniform(0.2, 1.6, 4)) + np.arange(4) * 0.05
        c = rng.normal(size=(4, p))
        probs.append(Targets(t, c, c - 0.4, c + 0.4, start_s=0.0, end_s=2.0))
    cfg = SynthesisConfig(gamma=300.0)
    ours = synthesize_batch(probs, cfg, errors="collect")
    with numpy_stacked_path():
        before = synthesize_batch(probs, cfg, errors="collect")
    solved = 0
    for a, b in zip(ours, before):
        assert isinstance(a, Exception) == isinstance(b, Exception)
        if isinstance(a, Exception):
            continue
        solved += 1
        assert a.pc_status == b.pc_status and a.status == b.status
        assert a.control_points.shape == b.control_points.shape
        np.testing.assert_allclose(a.objective, b.objective, rtol=OBJ_RTOL, atol=1e-15)
        scale = np.abs(b.control_points).max()
        np.testing.assert_allclose(a.control_points, b.control_points, rtol=0, atol=X_TOL * scale)
        for name in ("gamma", "start_value", "end_value", "knots"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert 10 <= solved < len(probs)  # some infeasible (a PC whose range gamma cannot meet)

"""The batched paths of the synthesis solver against the one-problem-at-a-time ones and an
independent solver: the certified active-set steps against daqp on random QPs (infeasible ones
never certified), the stacked path against the per-structure daqp path and clarabel on varied
problems, and the diagnosis of collected infeasible problems made only when used."""

import pickle

import daqp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from visemecap.errors import InfeasibleError
from visemecap.toolkit.synthesis import (
    SynthesisConfig,
    SynthesisInfeasibleError,
    Targets,
    active_set,
    synthesize_batch,
)
from visemecap.toolkit.synthesis import infeasible as infeasible_mod
from visemecap.toolkit.synthesis.column_qp import DAQP_SETTINGS
from visemecap.toolkit.synthesis.gamma import auto_gamma
from visemecap.toolkit.synthesis.model import CONSTRAINT_GROUPS
from visemecap.toolkit.synthesis.problem import build_structure

from .test_synthesis_properties import problems

SETTINGS = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def random_qps(rng, n_cols, n=6, m=14, width=0.3):
    """Strictly convex QPs with unit-norm rows around a random point: bounds of varied width,
    some one-sided, some equal (an equality row)."""
    a = rng.normal(size=(n, n))
    hess = a @ a.T + 0.1 * np.eye(n)
    rows = rng.normal(size=(m, n))
    rows /= np.linalg.norm(rows, axis=1, keepdims=True)
    centre = rng.normal(size=(n_cols, n)) @ rows.T
    half = rng.uniform(0, width, (n_cols, m))
    lower, upper = centre - half, centre + half
    lower[rng.random((n_cols, m)) < 0.2] = -np.inf
    upper[rng.random((n_cols, m)) < 0.2] = np.inf
    f = rng.normal(size=(n_cols, n)) * 3.0
    return hess, rows, f, lower, upper


@pytest.mark.parametrize("seed", range(4))
def test_certified_columns_are_daqps_optimum_and_infeasible_ones_are_never_certified(seed):
    rng = np.random.default_rng(seed)
    hess, rows, f, lower, upper = random_qps(rng, 200, width=1.0)
    lower[:20, 0], upper[:20, 0] = 1.0, -1.0  # empty ranges: infeasible columns
    y, certified, _ = active_set.solve_stacked(
        active_set.factors(hess, rows), np.zeros(len(f), np.int64), f, lower, upper
    )
    assert not certified[:20].any()
    assert certified[20:].sum() > 20  # the rest go to daqp
    for j in np.flatnonzero(certified):
        ref, _, flag, _ = daqp.solve(hess, f[j], rows, upper[j], lower[j], **DAQP_SETTINGS)
        assert flag == 1
        obj_ours, obj_ref = (0.5 * v @ hess @ v + f[j] @ v for v in (y[j], ref))
        assert obj_ours == pytest.approx(obj_ref, rel=1e-10, abs=1e-12)
        assert np.allclose(y[j], ref, rtol=1e-7, atol=1e-8)
        g = rows @ y[j]
        assert np.all(g <= upper[j] + 1e-10) and np.all(g >= lower[j] - 1e-10)


def test_stacked_matrices_are_the_per_structure_ones():
    from visemecap.toolkit.synthesis.stacked import build_stacked

    rng = np.random.default_rng(2)
    tgs = [
        Targets(
            np.array([0.2, 0.45, 0.6]) + d,
            np.zeros(3),
            -np.ones(3),
            np.ones(3),
            start_s=0.0,
            end_s=0.9,
        )
        for d in rng.uniform(0, 0.05, 5)
    ]
    cfg = SynthesisConfig(gamma=100.0)
    st_, held, which = build_stacked(tgs, [cfg] * len(tgs))
    assert held.all()
    for b, tg in enumerate(tgs):
        ref = build_structure(tg, cfg)
        k = which[b]
        for name in ("knot_vector", "b_targets", "gram", "hessian", "g_scale"):
            assert np.allclose(getattr(st_, name)[k], getattr(ref, name), rtol=1e-12, atol=1e-12)
        assert np.array_equal(st_.kept, ref.kept)
        # another orthonormal basis of the same null space (QR, not SVD): same projector
        z, z_ref = st_.null[k], ref.null
        assert np.allclose(z.T @ z, np.eye(z.shape[1]), atol=1e-12)
        assert np.allclose(z @ z.T, z_ref @ z_ref.T, atol=1e-12)
        assert np.allclose(st_.particular[k], ref.particular, atol=1e-10)


VARIANTS = {
    "coart": {},
    "enhanced": {"local_accel": True},
    "no-2.7": {"zero_accel": False},
    "ranges": {"global_accel": False, "gamma": None},
    "no-boundary": {"boundary": False},
}


@SETTINGS
@given(
    st.lists(problems(max_targets=5), min_size=3, max_size=6),
    st.sampled_from(sorted(VARIANTS)),
    st.floats(1.02, 2.0),
    st.integers(0, 2**31 - 1),
)
def test_stacked_path_reaches_the_per_structure_and_clarabel_optimum(tgs, variant, slack, seed):
    rng = np.random.default_rng(seed)
    probs, cfgs = [], []
    for tg in tgs:
        n = tg.n_targets
        tg = Targets(
            tg.times_s,
            tg.centre,
            tg.lower,
            tg.upper,
            a=rng.uniform(-1, 1, n),
            accel_bounds=rng.uniform(50, 400, n - 1),
            start_s=tg.start_s,
            end_s=tg.end_s,
        )
        cfg = SynthesisConfig(start_value=0.0, end_value=0.0).with_(**VARIANTS[variant])
        if cfg.global_accel:  # from nearly the smallest feasible (many active rows) to loose
            auto = cfg.with_(gamma="auto")
            try:
                g_min = float(auto_gamma(build_structure(tg, auto), tg, auto)[0])
            except InfeasibleError:  # infeasible without gamma: kept, at any gamma
                g_min = 100.0
            cfg = cfg.with_(gamma=g_min * slack)
        probs.append(tg)
        cfgs.append(cfg)
    ours = synthesize_batch(probs, configs=cfgs, errors="collect")
    loop = synthesize_batch(probs, configs=cfgs, solver="daqp-loop", errors="collect")
    ref = synthesize_batch(probs, configs=cfgs, solver="clarabel", errors="collect")
    for a, b, c in zip(ours, loop, ref):
        assert isinstance(a, Exception) == isinstance(b, Exception)
        if isinstance(a, Exception):
            continue
        assert a.status == b.status == "optimal"
        assert a.objective[0] == pytest.approx(b.objective[0], rel=1e-9, abs=1e-12)
        assert np.allclose(a.control_points, b.control_points, rtol=1e-6, atol=1e-7)
        if c.status == "optimal":
            assert a.objective[0] == pytest.approx(c.objective[0], rel=1e-7, abs=1e-10)


def test_collected_infeasible_problems_are_diagnosed_only_when_used(monkeypatch):
    calls = []
    real = infeasible_mod.diagnose
    import visemecap.toolkit.synthesis.solve as solve_mod

    monkeypatch.setattr(solve_mod, "diagnose", lambda *a, **k: calls.append(1) or real(*a, **k))
    t = Targets(
        [0.0, 0.2, 0.35, 0.5, 0.7],
        [0.0, 1.5, -1.0, 1.2, 0.0],
        [-0.1, 1.2, -1.2, 0.9, -0.1],
        [0.1, 1.8, -0.7, 1.4, 0.1],
    )
    cfg = SynthesisConfig(gamma=5.0)  # far below the smallest feasible gamma
    out = synthesize_batch([t, t], cfg, errors="collect")
    assert all(isinstance(e, SynthesisInfeasibleError) for e in out) and calls == []
    with pytest.raises(SynthesisInfeasibleError) as eager:
        synthesize_batch([t], cfg)
    assert len(calls) == 1
    lazy = out[0]
    assert str(lazy) == str(eager.value) and len(calls) == 2
    assert lazy.groups == eager.value.groups and lazy.min_gamma == eager.value.min_gamma
    assert lazy.target_indices == eager.value.target_indices and lazy.exit_code == 4
    back = pickle.loads(pickle.dumps(out[1]))  # a worker sends it back: diagnosed there
    assert type(back) is SynthesisInfeasibleError and str(back) == str(eager.value)
    assert back.items == eager.value.items and len(calls) == 3


def test_stacked_spline_baseline_is_the_per_timing_one():
    """spline_control_points_stacked: the same knots and (to rounding) control points as
    spline_baseline_batch, per-problem boundary values; a target at a domain end and a bad
    boundary value take the per-problem path (and its error)."""
    from visemecap.toolkit.synthesis.baseline import (
        spline_baseline_batch,
        spline_control_points_stacked,
    )

    rng = np.random.default_rng(7)
    problems, configs = [], []
    for i in range(12):
        t = np.sort(rng.uniform(0.2, 1.8, 5))
        c = rng.normal(size=(5, 2))
        start = float(t[0]) if i % 3 == 0 else 0.1  # every third: a target at the start
        problems.append(Targets(t, c, c, c, start_s=start, end_s=2.0))
        configs.append(
            SynthesisConfig(
                ranges=False,
                global_accel=False,
                zero_accel=False,
                gamma=None,
                start_value=None if i % 3 == 0 else rng.normal(size=2),
                end_value=float(i),
                knots_per_gap=2 + i % 2,
            )
        )
    got = spline_control_points_stacked(problems, configs)
    for (kv, x), p, c in zip(got, problems, configs):
        ref = spline_baseline_batch([p], c)[0]
        assert np.array_equal(kv, ref.knots)
        np.testing.assert_allclose(x, ref.control_points, rtol=1e-9, atol=1e-9)
    bad = configs[1].with_(start_value=np.zeros(3))  # 3 values for 2 PCs: the same error
    with pytest.raises(Exception) as per_problem:
        spline_baseline_batch([problems[1]], bad)
    with pytest.raises(type(per_problem.value)):
        spline_control_points_stacked([problems[1]], [bad])


def test_one_pc_boundary_values_of_every_kind_on_the_stacked_path():
    """Start and end values given as None (the first / last centre), a float, a NumPy scalar
    and a one-element array, mixed in one stack of one-PC problems: the values used, the
    objectives and the constraint names are the per-structure path's."""
    rng = np.random.default_rng(4)
    kinds = (None, 0.25, np.float64(-0.5), np.array([0.75]))
    probs, cfgs = [], []
    for i in range(12):
        t = np.sort(rng.uniform(0.2, 1.8, 4)) + np.arange(4) * 0.05
        c = rng.normal(size=4)
        probs.append(Targets(t, c, c - 0.3, c + 0.3, start_s=0.0, end_s=2.2))
        cfgs.append(
            SynthesisConfig(
                gamma=5000.0, start_value=kinds[i % 4], end_value=kinds[(i + 1) % 4]
            ).with_(local_accel=bool(i % 2))
        )
    ours = synthesize_batch(probs, configs=cfgs)
    loop = synthesize_batch(probs, configs=cfgs, solver="daqp-loop")
    for a, b, cfg in zip(ours, loop, cfgs):
        assert a.solver == "daqp" and a.status == b.status == "optimal"
        np.testing.assert_array_equal(a.start_value, b.start_value)
        np.testing.assert_array_equal(a.end_value, b.end_value)
        assert a.objective[0] == pytest.approx(b.objective[0], rel=1e-9, abs=1e-12)
        assert a.constraints == b.constraints == cfg.constraints
        assert a.constraints == tuple(g for g in CONSTRAINT_GROUPS if getattr(cfg, g))

"""The stacked synthesis path as vectorised NumPy, as it was before its per-column loops were
compiled: kept to measure the compiled path against (``benchmarks/synth.py``) and to show that
both reach the same optima (``tests/toolkit/test_synthesis_compiled.py``).

:func:`numpy_stacked_path` swaps these in for the compiled ones inside a ``with`` block: the
stack's matrices (basis by :func:`toolkit.synthesis.bspline.basis`, Gram by
:func:`~toolkit.synthesis.bspline.accel_gram`), the reduction of every column and the certified
active-set steps (stacked ``np.linalg.solve`` on padded working sets, ten steps at most, daqp
for the rest). The grouping, the records and the per-structure path are the package's own.

Only the tests and the benchmarks use this module.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import contextmanager

import daqp
import numpy as np

from visemecap.toolkit.synthesis import active_set, bspline, stacked
from visemecap.toolkit.synthesis.column_qp import DAQP_SETTINGS, FEASIBILITY_TOL
from visemecap.toolkit.synthesis.model import SynthesisConfig, Targets
from visemecap.toolkit.synthesis.problem import ZERO_ROW, boundary_rows
from visemecap.toolkit.synthesis.stacked import (
    StackedColumns,
    StackedStructures,
    _normalise,
    pattern_key,
)

PRIMAL_TOL, PRIMAL_RTOL = active_set.PRIMAL_TOL, active_set.PRIMAL_RTOL
DUAL_TOL = active_set.DUAL_TOL
MAX_STEPS = 10


@contextmanager
def numpy_stacked_path():
    """Inside: ``synthesize_batch`` (and the evaluation's stacked takes) build and solve their
    stacks with the NumPy implementation of this module."""
    saved = stacked._build_unique, stacked.solve_stacked_columns
    stacked._build_unique, stacked.solve_stacked_columns = _build_unique, solve_stacked_columns
    try:
        yield
    finally:
        stacked._build_unique, stacked.solve_stacked_columns = saved


def _build_unique(
    problems: Sequence[Targets], configs: Sequence[SynthesisConfig]
) -> tuple[StackedStructures | None, np.ndarray]:
    """The stack of distinct timings of one pattern, and which of them it holds."""
    cfg0, tg0 = configs[0], problems[0]
    kpg = cfg0.knots_per_gap
    _, _, boundary, zero_accel, open_start, open_end = pattern_key(tg0, cfg0)
    t = np.stack([p.times_s for p in problems])  # (B, n)
    n_prob, n = t.shape
    start = np.array([p.start_s for p in problems])[:, None]
    end = np.array([p.end_s for p in problems])[:, None]
    parts = [start, t[:, int(not open_start) : n - int(not open_end)], end]
    knots = bspline.knots_from_breakpoints(np.hstack(parts), kpg)
    kv = bspline.clamped_knot_vector(knots)
    n_knots, n_ctrl = knots.shape[1], kv.shape[1] - 4
    b_t = bspline.basis(kv, t)
    d2_k = bspline.basis(kv, knots, 2)
    at_knot = (np.arange(n) + int(open_start)) * (kpg + 1)  # every target instant is a knot
    h = (knots[:, -1] - knots[:, 0]) * (kpg + 1) / (n_knots - 1)
    gram = h[:, None, None] ** 3 * bspline.accel_gram(knots, d2_k)
    b_tt = np.swapaxes(b_t, 1, 2)
    mu = np.array([c.mu for c in configs])
    hess = 2.0 * (b_tt @ b_t + mu[:, None, None] * gram)
    tol = 1e-12 * (knots[:, -1] - knots[:, 0])[:, None, None]
    seg = (knots[:, :, None] >= t[:, None, :-1] - tol) & (knots[:, :, None] <= t[:, None, 1:] + tol)

    eq = []
    if boundary:
        eq.append(boundary_rows(knots, d2_k))
    if zero_accel:
        # a target at a domain end repeats the boundary's S'' = 0 row there: keep one of them
        ends_fixed = (0, n_knots - 1) if boundary else ()
        eq.append(d2_k[:, [k for k in at_knot if k not in ends_fixed]])
    use = np.ones(n_prob, bool)
    if eq:
        e_rows, e_scale = _normalise(np.concatenate(eq, axis=1))
        # QR of E^T instead of the per-structure SVD (4x faster here): for E of full row rank
        # Z = Q2 spans null(E) and E^+ = Q1 R1^-T; another basis of the same null space, so the
        # same optimum x. A (nearly) dependent set of equalities leaves for the other path.
        q, r_full = np.linalg.qr(np.swapaxes(e_rows, 1, 2), mode="complete")
        m_e = e_rows.shape[1]
        r1 = r_full[:, :m_e]
        diag = np.abs(np.diagonal(r1, axis1=1, axis2=2))
        use &= diag.min(axis=1) > 1e-8 * diag.max(axis=1)
        null = q[:, :, m_e:]
        r1_safe = np.where(use[:, None, None], r1, np.eye(m_e))
        particular = q[:, :, :m_e] @ np.swapaxes(np.linalg.inv(r1_safe), 1, 2)
    else:
        e_scale = np.zeros((n_prob, 0))
        null = np.broadcast_to(np.eye(n_ctrl), (n_prob, n_ctrl, n_ctrl))
        particular = np.zeros((n_prob, n_ctrl, 0))
    if null.shape[2] == 0:
        return None, np.zeros(n_prob, bool)
    hess_y = np.swapaxes(null, 1, 2) @ hess @ null
    try:
        np.linalg.cholesky(hess_y)
    except np.linalg.LinAlgError:  # which ones are singular: the per-structure path says why
        ev_min = np.linalg.eigvalsh(hess_y)[:, 0]
        use &= ev_min > 1e-12 * np.abs(hess_y).max(axis=(1, 2))
    ineq = np.concatenate((b_t, d2_k), axis=1)
    g = ineq @ null
    g_norm = np.linalg.norm(g, axis=2)
    kept_each = g_norm > ZERO_ROW * np.linalg.norm(ineq, axis=2)
    kept = kept_each[np.flatnonzero(use)[0]] if use.any() else kept_each[0]
    use &= (kept_each == kept).all(axis=1)
    if not use.any():
        return None, use
    sel = np.flatnonzero(use)
    g_kept = g[sel][:, kept] / g_norm[sel][:, kept, None]
    return (
        StackedStructures(
            knots=knots[sel],
            knot_vector=kv[sel],
            mu=mu[sel],
            b_targets=b_t[sel],
            gram=gram[sel],
            hessian=hess[sel],
            eq_scale=e_scale[sel],
            null=np.ascontiguousarray(null[sel]),
            particular=particular[sel],
            hess_y=hess_y[sel],
            ineq_rows=ineq[sel],
            g_rows=g_kept,
            g_scale=g_norm[sel][:, kept],
            kept=kept,
            knot_in_segment=seg[sel],
        ),
        use,
    )


def _boundary_values(problems, configs, name: str, row: int, n_pcs: np.ndarray) -> np.ndarray:
    """Start (row 0) or end (row -1) value of every column: the setting, or the centre there."""
    out = np.concatenate([p.centre[row] for p in problems])
    values = [getattr(c, name) for c in configs]
    given = [b for b, v in enumerate(values) if v is not None]
    if not given:
        return out
    if len(out) == len(configs):  # one PC each: one assignment
        out[given] = [
            v if type(v) is float else float(np.asarray(v, float).reshape(-1)[0])
            for v in (values[b] for b in given)
        ]
        return out
    first = np.concatenate(([0], np.cumsum(n_pcs))).tolist()
    for b in given:
        out[first[b] : first[b + 1]] = values[b]
    return out


def solve_stacked_columns(
    problems: Sequence[Targets],
    configs: Sequence[SynthesisConfig],
    gammas: Sequence[np.ndarray],
    st: StackedStructures,
    which: np.ndarray,
) -> StackedColumns:
    """Solve every PC of ``problems`` as columns.

    ``which[b]`` is the stack entry holding problem b's timing; ``gammas[b]`` is its numeric
    gamma per PC (NaN = off).
    """
    n_pcs = np.array([p.n_pcs for p in problems])
    one_pc = bool((n_pcs == 1).all())
    owner = np.arange(len(problems)) if one_pc else np.repeat(np.arange(len(problems)), n_pcs)
    timing = which[owner]  # stack entry of every column
    n_cols, n_knots = len(owner), st.knots.shape[1]
    cat = lambda arrs: np.concatenate(arrs, axis=1).T  # noqa: E731  (n, cols) blocks -> (C, n)
    centre, lower, upper = (
        cat([getattr(p, f) for p in problems]) for f in ("centre", "lower", "upper")
    )
    a = cat([p.a for p in problems])
    goal = centre + a * np.where(a >= 0, upper - centre, centre - lower)  # Targets.goal
    cfg_of = {id(c): c for c in configs}
    flags_of = {k: (c.ranges, c.global_accel, c.local_accel) for k, c in cfg_of.items()}
    per_cfg = [flags_of[id(c)] for c in configs]
    ranges = np.array([f[0] for f in per_cfg])[owner][:, None]
    lower = np.where(ranges, lower, -np.inf)
    upper = np.where(ranges, upper, np.inf)
    gamma = np.concatenate(gammas)
    gamma = np.where(np.array([f[1] for f in per_cfg])[owner], gamma, np.nan)
    bound = np.broadcast_to(np.where(np.isnan(gamma), np.inf, gamma)[:, None], (n_cols, n_knots))
    local = [f[2] and p.accel_bounds is not None for p, f in zip(problems, per_cfg)]
    if any(local) and problems[0].n_targets > 1:
        lam = np.full((n_cols, problems[0].n_targets - 1), np.inf)
        lam[np.repeat(local, n_pcs)] = cat([p.accel_bounds for p, on in zip(problems, local) if on])
        seg = st.knot_in_segment[timing]
        bound = np.minimum(bound, np.where(seg, lam[:, None, :], np.inf).min(axis=2))
    start_v = _boundary_values(problems, configs, "start_value", 0, n_pcs)
    end_v = _boundary_values(problems, configs, "end_value", -1, n_pcs)
    rhs = np.zeros((n_cols, st.particular.shape[2]))
    if configs[0].boundary:  # rows 0 and 1 are S(start) and S(end)
        rhs[:, 0] = start_v / st.eq_scale[timing, 0]
        rhs[:, 1] = end_v / st.eq_scale[timing, 1]

    # the reduced QP of every column (problem.reduce with a leading axis)
    x0 = np.einsum("cij,cj->ci", st.particular[timing], rhs)
    b_t = st.b_targets[timing]
    grad0 = np.einsum("cij,cj->ci", st.hessian[timing], x0) - 2.0 * np.einsum(
        "cti,ct->ci", b_t, goal
    )
    null = st.null[timing]
    f = np.einsum("cij,ci->cj", null, grad0)
    lo = np.concatenate((lower, -bound), axis=1)
    hi = np.concatenate((upper, bound), axis=1)
    ax0 = np.einsum("cij,cj->ci", st.ineq_rows[timing], x0)
    kept = st.kept
    scale = st.g_scale[timing]
    red_lo = (lo[:, kept] - ax0[:, kept]) / scale
    red_hi = (hi[:, kept] - ax0[:, kept]) / scale
    if (~kept).any():
        fixed = ~kept
        fixed_violation = np.maximum(ax0[:, fixed] - hi[:, fixed], lo[:, fixed] - ax0[:, fixed])
        fixed_violation = fixed_violation.max(axis=1)
    else:
        fixed_violation = np.full(n_cols, -np.inf)

    fac = active_set.factors(st.hess_y, st.g_rows)
    y, certified, steps = numpy_solve_stacked(
        active_set.Factors(fac.hinv[timing], fac.w[timing], fac.mm[timing]),
        st.g_rows[timing],
        f,
        red_lo,
        red_hi,
    )
    flags = np.where(certified, 1, 0)
    for c in np.flatnonzero(~certified).tolist():  # the rest: daqp, one column at a time
        b = timing[c]
        yc, _, flag, info = daqp.solve(
            st.hess_y[b], f[c], st.g_rows[b], red_hi[c], red_lo[c], **DAQP_SETTINGS
        )
        y[c], flags[c], steps[c] = yc, flag, info["iterations"]
    x = x0 + np.einsum("cij,cj->ci", null, y)
    infeasible = ((fixed_violation > FEASIBILITY_TOL) | (flags == -1)).tolist()
    fit = np.sum((np.einsum("cti,ci->ct", b_t, x) - goal) ** 2, axis=1)
    smooth = st.mu[timing] * np.sum((st.gram[timing] @ x[:, :, None])[:, :, 0] * x, axis=1)
    status_of = {1: "optimal"}
    status = [
        status_of.get(fl) or ("optimal" if fl >= 1 else f"failed: daqp exit flag {fl}")
        for fl in flags.tolist()
    ]
    first = np.concatenate(([0], np.cumsum(n_pcs))).tolist()
    return StackedColumns(first, x, infeasible, status, fit, smooth, gamma, start_v, end_v, steps)


def _solve_each(a: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Stacked ``a x = rhs``; NaN rows for singular systems (dependent working sets)."""
    try:
        return np.linalg.solve(a, rhs[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:  # a dependent working set somewhere
        # the determinant comes from the same LU factorisation as the solve: exactly 0 where
        # the solve meets a zero pivot, so the others are solved as before, in one call
        singular = np.linalg.det(a) == 0.0
        out = np.full(rhs.shape, np.nan)
        ok = np.flatnonzero(~singular)
        try:
            out[ok] = np.linalg.solve(a[ok], rhs[ok][:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:  # (not met) column by column
            for b in ok.tolist():
                try:
                    out[b] = np.linalg.solve(a[b], rhs[b])
                except np.linalg.LinAlgError:
                    pass
        return out


def numpy_solve_stacked(
    fac: active_set.Factors, g_rows: np.ndarray, f: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve B reduced QPs together.

    Parameters
    ----------
    fac : :class:`Factors` stacked per column (leading size B) or shared (leading size 1).
    g_rows : (B, m, n) or (1, m, n) unit-norm rows.
    f : (B, n) linear terms; lower, upper : (B, m) row bounds (+-inf = free).

    Returns
    -------
    y : (B, n) solutions (meaningful where certified); certified : (B,) bool; steps : (B,) int.
    """
    n_cols, m = lower.shape
    shared = len(fac.mm) == 1
    y_u = -f @ fac.hinv[0] if shared else -np.einsum("bij,bj->bi", fac.hinv, f)
    gy_u = y_u @ g_rows[0].T if len(g_rows) == 1 else np.einsum("bij,bj->bi", g_rows, y_u)
    tol = PRIMAL_TOL + PRIMAL_RTOL * np.maximum(
        np.abs(np.where(np.isfinite(lower), lower, 0.0)),
        np.abs(np.where(np.isfinite(upper), upper, 0.0)),
    )
    y = y_u.copy()
    steps = np.zeros(n_cols, int)
    at_up, at_lo = gy_u > upper + tol, gy_u < lower - tol
    certified = ~(at_up | at_lo).any(axis=1)
    # the columns still stepping, and their data (compacted as columns finish)
    cols = np.flatnonzero(~certified)
    at_up, at_lo = at_up[cols], at_lo[cols]
    gu, lo, up, tl = gy_u[cols], lower[cols], upper[cols], tol[cols]
    mm = fac.mm[0] if shared else fac.mm[cols]
    for step in range(1, MAX_STEPS + 1):
        if not len(cols):
            break
        k = len(cols)
        act = at_up | at_lo
        n_act = act.sum(axis=1)
        a = int(n_act.max())
        # the working set of each column as a short list of rows (padded with identity rows),
        # so the system is a x a, not m x m
        order = np.argsort(~act, axis=1, kind="stable")[:, :a]  # active rows first
        valid = np.arange(a) < n_act[:, None]
        rows = np.arange(k)[:, None]
        bound = np.where(at_up, up, np.where(at_lo, lo, 0.0))
        rhs = np.where(valid, (gu - bound)[rows, order], 0.0)
        if shared:
            m_act = mm[order]  # (k, a, m): rows of M in the working set
        else:
            m_act = mm[rows, order]
        sub = np.take_along_axis(m_act, order[:, None, :], axis=2)  # (k, a, a)
        both = valid[:, :, None] & valid[:, None, :]
        sub = np.where(both, sub, 0.0)
        diag = np.arange(a)
        sub[:, diag, diag] = np.where(valid, sub[:, diag, diag], 1.0)
        lam_a = _solve_each(sub, rhs) if a else np.zeros((k, 0))
        lam_a = np.where(valid, lam_a, 0.0)
        gy = gu - np.einsum("kam,ka->km", m_act, lam_a)
        lam = np.zeros((k, m))
        np.put_along_axis(lam, order, lam_a, axis=1)
        lam = np.where(act, lam, 0.0)
        ok_lam = np.isfinite(lam_a).all(axis=1)
        scale = DUAL_TOL * np.maximum(np.abs(lam).max(axis=1, initial=0.0), 1e-300)[:, None]
        dual_bad = (at_up & (lam < -scale)) | (at_lo & (lam > scale))
        # every row within its bounds, and a row with a multiplier exactly at its bound: with
        # y = y_u - W^T l stationarity holds by construction, so this completes the KKT check
        over_up, over_lo = gy - up - tl, lo - tl - gy
        primal_bad = (over_up > 0) | (over_lo > 0) | (act & (np.abs(gy - bound) > tl))
        done = ok_lam & ~dual_bad.any(axis=1) & ~primal_bad.any(axis=1)
        if done.any():
            fin = cols[done]
            w = fac.w[0] if shared else fac.w[fin]
            y[fin] = y_u[fin] - (lam[done] @ w if shared else np.einsum("bij,bi->bj", w, lam[done]))
            certified[fin] = True
            steps[fin] = step
        # one change at a time, as in a dual active-set method: drop the rows whose multiplier
        # has the wrong sign, or else add the most violated row at the bound it violates
        worst = np.argmax(np.maximum(over_up, over_lo), axis=1)
        at_up &= ~dual_bad
        at_lo &= ~dual_bad
        add = np.flatnonzero(~dual_bad.any(axis=1))
        at_up[add, worst[add]] |= over_up[add, worst[add]] > 0
        at_lo[add, worst[add]] |= over_lo[add, worst[add]] > 0
        keep = ~done & ok_lam
        cols, at_up, at_lo = cols[keep], at_up[keep], at_lo[keep]
        gu, lo, up, tl = gu[keep], lo[keep], up[keep], tl[keep]
        if not shared:
            mm = mm[keep]
    return y, certified, steps

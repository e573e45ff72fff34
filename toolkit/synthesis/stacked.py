"""Many utterances with the same *pattern* solved as one stack of arrays.

Takes of one item have different instants, so each has its own :class:`~.problem.Structure`;
but takes with the same number of targets, knots per gap, equality constraints and domain ends
(before / at the first and last target) have matrices of the same shapes. This module builds
those matrices for a whole group at once (leading axis = problem), solves every column with the
batched certified active-set method of :mod:`toolkit.synthesis.active_set`, hands the few
uncertified columns to daqp, and returns the same :class:`~.model.SynthesisResult` objects as the
per-structure path of :mod:`toolkit.synthesis.solve` (the formulation is the one of
:mod:`toolkit.synthesis.problem`, written with a leading axis; the tests compare both paths).

A problem leaves the stack for the per-structure path when its structure cannot be built the
same way (its equalities are nearly dependent, the rows they fix differ from the group's, the
reduced Hessian is singular): that path then raises the right error or solves it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import daqp
import numpy as np
from numba import njit

from . import active_set, bspline
from .column_qp import DAQP_SETTINGS, FEASIBILITY_TOL
from .model import SynthesisConfig, SynthesisResult, Targets
from .problem import ZERO_ROW, boundary_rows, structure_key

SOLVER_NAME = "daqp"  # the same exact optimum as the per-structure path (see module docstring)


def pattern_key(targets: Targets, config: SynthesisConfig) -> tuple:
    """Problems with equal keys have matrices of equal shapes."""
    t = targets.times_s
    return (
        len(t),
        config.knots_per_gap,
        config.boundary,
        config.zero_accel,
        bool(targets.start_s < t[0]),
        bool(targets.end_s > t[-1]),
    )


@dataclass
class StackedStructures:
    """Timing matrices of B problems of one pattern (see :class:`~.problem.Structure` for
    each field's meaning), leading axis = problem."""

    knots: np.ndarray  # (B, K)
    knot_vector: np.ndarray  # (B, K + 6)
    mu: np.ndarray  # (B,)
    b_targets: np.ndarray  # (B, n, n_ctrl)
    gram: np.ndarray  # (B, n_ctrl, n_ctrl)
    hessian: np.ndarray  # (B, n_ctrl, n_ctrl)
    eq_scale: np.ndarray  # (B, m_e)
    null: np.ndarray  # (B, n_ctrl, n_free)
    particular: np.ndarray  # (B, n_ctrl, m_e)
    hess_y: np.ndarray  # (B, n_free, n_free)
    ineq_rows: np.ndarray  # (B, n + K, n_ctrl)
    g_rows: np.ndarray  # (B, m_kept, n_free)
    g_scale: np.ndarray  # (B, m_kept)
    kept: np.ndarray  # (n + K,) bool, the same for the whole stack
    knot_in_segment: np.ndarray  # (B, K, n - 1)


def _normalise(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norm = np.linalg.norm(rows, axis=-1)
    return rows / np.where(norm > 0, norm, 1.0)[..., None], norm


def build_stacked(
    problems: Sequence[Targets], configs: Sequence[SynthesisConfig]
) -> tuple[StackedStructures | None, np.ndarray, np.ndarray]:
    """Matrices of problems of one pattern, built once per distinct timing.

    Returns the stack, a (B,) mask of the problems it holds (the others go to the per-structure
    path; the stack is None when none is left) and, per problem, the index of its timing in
    the stack.
    """
    index: dict[tuple, int] = {}
    first_of = [
        index.setdefault(structure_key(t, c), len(index)) for t, c in zip(problems, configs)
    ]
    which = np.array(first_of)
    uniq = np.unique(which, return_index=True)[1]
    st, held = _build_unique([problems[i] for i in uniq], [configs[i] for i in uniq])
    if st is None:
        return None, np.zeros(len(problems), bool), which
    position = np.cumsum(held) - 1  # entry of each held timing in the stack
    return st, held[which], position[which]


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
    at_knot = (np.arange(n) + int(open_start)) * (kpg + 1)  # every target instant is a knot
    h = (knots[:, -1] - knots[:, 0]) * (kpg + 1) / (n_knots - 1)
    mu = np.array([c.mu for c in configs])
    b_t = np.empty((n_prob, n, n_ctrl))
    d2_k = np.empty((n_prob, n_knots, n_ctrl))
    gram = np.empty((n_prob, n_ctrl, n_ctrl))
    hess = np.empty((n_prob, n_ctrl, n_ctrl))
    _timing_matrices(kv, knots, at_knot, h**3, mu, b_t, d2_k, gram, hess)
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


@njit(cache=True, error_model="numpy")
def _timing_matrices(kv, knots, at_knot, h3, mu, b_t, d2_k, gram, hess):  # pragma: no cover
    """S(t_i) rows ``b_t`` (B, n, n_ctrl), S''(knot) rows ``d2_k`` (B, K, n_ctrl), the Gram
    matrix h³∫S''² ``gram`` and the Hessian 2 (BᵀB + mu P) ``hess`` (B, n_ctrl, n_ctrl) of
    every timing (compiled). The basis is :func:`toolkit.synthesis.bspline.basis`'s
    Cox–de Boor recursion, the same operations on the four (three at a knot) B-splines that
    are not zero there, so the same bits; the target instants are knots ``at_knot`` exactly.
    The Gram matrix is :func:`toolkit.synthesis.bspline.accel_gram`'s."""
    n_prob, n_knots = knots.shape
    n_kv = kv.shape[1]
    n_ctrl = n_kv - 4
    last_span = n_kv - 5
    vals = np.zeros((n_knots, n_ctrl))
    n1 = np.empty(n_kv)
    n2 = np.empty(n_kv)
    md2 = np.empty((n_knots, n_ctrl))
    d1 = np.empty(2)  # degree-1 values of the B-splines span-1 and span
    for b in range(n_prob):
        u = kv[b]
        for k in range(n_knots):
            x = min(max(knots[b, k], u[0]), u[n_kv - 1])
            span = -1
            for i in range(n_kv):
                if x >= u[i]:
                    span += 1
            span = min(span, last_span)
            # degree 0..3 values of the B-splines span-3..span (others are 0), and degree 1
            # for the second derivative, as bspline._basis_degree / bspline.basis
            for i in range(span - 3, span + 2):
                n1[i] = 0.0
            n1[span] = 1.0
            for d in range(1, 4):
                for i in range(span - d, span + 1):
                    den1 = u[i + d] - u[i]
                    den2 = u[i + d + 1] - u[i + 1]
                    inv1 = 1.0 / den1 if den1 > 0 else 0.0
                    inv2 = 1.0 / den2 if den2 > 0 else 0.0
                    n2[i] = ((x - u[i]) * inv1) * n1[i] + ((u[i + d + 1] - x) * inv2) * n1[i + 1]
                n2[span + 1] = 0.0
                for i in range(span - d, span + 2):
                    n1[i] = n2[i]
                if d == 1:
                    for i in range(span - 1, span + 1):
                        d1[i - span + 1] = n1[i]
            for j in range(n_ctrl):
                vals[k, j] = 0.0
                d2_k[b, k, j] = 0.0
            for i in range(span - 3, span + 1):
                vals[k, i] = n1[i]
            # S'': q (N_i / (u_i+q - u_i) - N_i+1 / (u_i+q+1 - u_i+1)) for q = 2, 3
            for i in range(span - 2, span + 1):
                lo = d1[i - span + 1] if i >= span - 1 else 0.0
                hi = d1[i - span + 2] if i + 1 <= span else 0.0
                den1 = u[i + 2] - u[i]
                den2 = u[i + 3] - u[i + 1]
                n2[i] = 2 * (
                    lo * (1.0 / den1 if den1 > 0 else 0.0) - hi * (1.0 / den2 if den2 > 0 else 0.0)
                )
            n2[span - 3] = 0.0
            n2[span + 1] = 0.0
            for i in range(span - 3, span + 1):
                den1 = u[i + 3] - u[i]
                den2 = u[i + 4] - u[i + 1]
                d2_k[b, k, i] = 3 * (
                    n2[i] * (1.0 / den1 if den1 > 0 else 0.0)
                    - n2[i + 1] * (1.0 / den2 if den2 > 0 else 0.0)
                )
        for i in range(len(at_knot)):
            for j in range(n_ctrl):
                b_t[b, i, j] = vals[at_knot[i], j]
        # P = D2^T M D2 (M: the linear elements' mass matrix on the knot intervals), times h³
        for k in range(n_knots):
            for j in range(n_ctrl):
                md2[k, j] = 0.0
        for k in range(n_knots - 1):
            step = knots[b, k + 1] - knots[b, k]
            for j in range(n_ctrl):
                md2[k, j] += step / 3.0 * d2_k[b, k, j] + step / 6.0 * d2_k[b, k + 1, j]
                md2[k + 1, j] += step / 3.0 * d2_k[b, k + 1, j] + step / 6.0 * d2_k[b, k, j]
        for i in range(n_ctrl):
            for j in range(n_ctrl):
                s = 0.0
                for k in range(n_knots):
                    s += d2_k[b, k, i] * md2[k, j]
                gram[b, i, j] = h3[b] * s
                s = 0.0
                for k in range(len(at_knot)):
                    s += b_t[b, k, i] * b_t[b, k, j]
                hess[b, i, j] = 2.0 * (s + mu[b] * gram[b, i, j])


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


@dataclass
class StackedColumns:
    """The solution of every column (PC) of B problems, problem after problem: C columns in
    all, problem b's are ``first[b]:first[b + 1]``."""

    first: list  # (B + 1,) offsets
    x: np.ndarray  # (C, n_ctrl) control points
    infeasible: list  # (C,) bool
    status: list  # (C,) "optimal" | "failed: ..." (meaningless where infeasible)
    fit: np.ndarray  # (C,)
    smoothness: np.ndarray  # (C,)
    gamma: np.ndarray  # (C,) NaN = off
    start_value: np.ndarray  # (C,)
    end_value: np.ndarray  # (C,)
    iterations: np.ndarray  # (C,)


def solve_stacked_columns(
    problems: Sequence[Targets],
    configs: Sequence[SynthesisConfig],
    gammas: Sequence[np.ndarray],
    st: StackedStructures,
    which: np.ndarray,
) -> StackedColumns:
    """Solve every PC of ``problems`` as columns.

    ``which[b]`` is the stack entry holding problem b's timing; ``gammas[b]`` is its numeric
    gamma per PC (NaN = off). The per-column work (the reduction, the certified steps, the
    control points, fit and smoothness) is compiled (:func:`_reduce_and_step`,
    :func:`_recover`): loops over the columns that index their timing's matrices, instead of
    stacked NumPy calls on per-column copies of them.
    """
    n_pcs = np.array([p.n_pcs for p in problems])
    one_pc = bool((n_pcs == 1).all())
    owner = np.arange(len(problems)) if one_pc else np.repeat(np.arange(len(problems)), n_pcs)
    timing = np.ascontiguousarray(which[owner], np.int64)  # stack entry of every column
    n_cols = len(owner)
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
    n_seg = problems[0].n_targets - 1
    local = [f[2] and p.accel_bounds is not None for p, f in zip(problems, per_cfg)]
    lam = np.full((n_cols, n_seg), np.inf)  # Eq. 2.5 per segment (inf = free)
    if any(local) and n_seg:
        lam[np.repeat(local, n_pcs)] = cat([p.accel_bounds for p, on in zip(problems, local) if on])
    start_v = _boundary_values(problems, configs, "start_value", 0, n_pcs)
    end_v = _boundary_values(problems, configs, "end_value", -1, n_pcs)
    rhs = np.zeros((n_cols, st.particular.shape[2]))
    if configs[0].boundary:  # rows 0 and 1 are S(start) and S(end)
        rhs[:, 0] = start_v / st.eq_scale[timing, 0]
        rhs[:, 1] = end_v / st.eq_scale[timing, 1]

    fac = active_set.factors(st.hess_y, st.g_rows)
    n_ctrl, n_free = st.null.shape[1:]
    m_kept = st.g_rows.shape[1]
    x0 = np.empty((n_cols, n_ctrl))
    f = np.empty((n_cols, n_free))
    red_lo, red_hi = np.empty((n_cols, m_kept)), np.empty((n_cols, m_kept))
    fixed_violation = np.empty(n_cols)
    y = np.zeros((n_cols, n_free))
    certified = np.zeros(n_cols, np.bool_)
    steps = np.zeros(n_cols, np.int64)
    _reduce_and_step(
        timing,
        st.particular,
        st.hessian,
        st.b_targets,
        st.null,
        st.ineq_rows,
        np.flatnonzero(st.kept),
        np.flatnonzero(~st.kept),
        st.g_scale,
        st.knot_in_segment,
        np.ascontiguousarray(goal),
        np.ascontiguousarray(lower),
        np.ascontiguousarray(upper),
        np.where(np.isnan(gamma), np.inf, gamma),
        lam,
        rhs,
        fac.hinv,
        fac.w,
        fac.mm,
        active_set.MAX_STEPS,
        x0,
        f,
        red_lo,
        red_hi,
        fixed_violation,
        y,
        certified,
        steps,
    )
    flags = np.where(certified, 1, 0)
    for c in np.flatnonzero(~certified).tolist():  # the rest: daqp, one column at a time
        b = timing[c]
        yc, _, flag, info = daqp.solve(
            st.hess_y[b], f[c], st.g_rows[b], red_hi[c], red_lo[c], **DAQP_SETTINGS
        )
        y[c], flags[c], steps[c] = yc, flag, info["iterations"]
    x = np.empty((n_cols, n_ctrl))
    fit, smooth = np.empty(n_cols), np.empty(n_cols)
    _recover(timing, st.null, st.b_targets, st.gram, st.mu, goal, x0, y, x, fit, smooth)
    infeasible = ((fixed_violation > FEASIBILITY_TOL) | (flags == -1)).tolist()
    status_of = {1: "optimal"}
    status = [
        status_of.get(fl) or ("optimal" if fl >= 1 else f"failed: daqp exit flag {fl}")
        for fl in flags.tolist()
    ]
    first = np.concatenate(([0], np.cumsum(n_pcs))).tolist()
    return StackedColumns(first, x, infeasible, status, fit, smooth, gamma, start_v, end_v, steps)


@njit(cache=True, error_model="numpy")
def _reduce_and_step(
    timing,
    particular,
    hessian,
    b_targets,
    null,
    ineq_rows,
    kept_rows,
    fixed_rows,
    g_scale,
    knot_in_segment,
    goal,
    lower,
    upper,
    gamma,
    lam,
    rhs,
    hinv,
    w,
    mm,
    max_steps,
    x0,
    f,
    red_lo,
    red_hi,
    fixed_violation,
    y,
    certified,
    steps,
):  # pragma: no cover  (compiled)
    """:func:`toolkit.synthesis.problem.reduce` of every column (c = E^+ e + Z y: x0, f, the
    bounds of the kept rows, the worst violation of the fixed ones), then the certified steps
    of :mod:`toolkit.synthesis.active_set` on them. Shapes: C columns, T timings; ``timing``
    (C,); the matrices (T, ...) as in :class:`StackedStructures`; goal, lower, upper (C, n);
    gamma (C,) (inf = off); lam (C, n - 1) per segment (inf = free); rhs (C, m_e)."""
    n_cols, n = goal.shape
    n_ctrl = x0.shape[1]
    n_free = f.shape[1]
    n_rows = ineq_rows.shape[1]
    n_knots = n_rows - n
    grad = np.empty(n_ctrl)
    ax0 = np.empty(n_rows)
    lo = np.empty(n_rows)
    hi = np.empty(n_rows)
    for c in range(n_cols):
        t = timing[c]
        for i in range(n_ctrl):
            s = 0.0
            for j in range(rhs.shape[1]):
                s += particular[t, i, j] * rhs[c, j]
            x0[c, i] = s
        for i in range(n_ctrl):
            s = 0.0
            for j in range(n_ctrl):
                s += hessian[t, i, j] * x0[c, j]
            for k in range(n):
                s -= 2.0 * b_targets[t, k, i] * goal[c, k]
            grad[i] = s
        for j in range(n_free):
            s = 0.0
            for i in range(n_ctrl):
                s += null[t, i, j] * grad[i]
            f[c, j] = s
        for r in range(n_rows):
            s = 0.0
            for i in range(n_ctrl):
                s += ineq_rows[t, r, i] * x0[c, i]
            ax0[r] = s
        for k in range(n):  # ranges, then |S''| at every knot
            lo[k], hi[k] = lower[c, k], upper[c, k]
        for k in range(n_knots):
            b = gamma[c]
            for i in range(lam.shape[1]):
                if knot_in_segment[t, k, i] and lam[c, i] < b:
                    b = lam[c, i]
            lo[n + k], hi[n + k] = -b, b
        for q in range(len(kept_rows)):
            r = kept_rows[q]
            red_lo[c, q] = (lo[r] - ax0[r]) / g_scale[t, q]
            red_hi[c, q] = (hi[r] - ax0[r]) / g_scale[t, q]
        worst = -np.inf
        for r in fixed_rows:
            worst = max(worst, ax0[r] - hi[r], lo[r] - ax0[r])
        fixed_violation[c] = worst
    active_set.certified_steps(
        hinv, w, mm, timing, f, red_lo, red_hi, max_steps, y, certified, steps
    )


@njit(cache=True, error_model="numpy")
def _recover(timing, null, b_targets, gram, mu, goal, x0, y, x, fit, smooth):  # pragma: no cover
    """Control points x = x0 + Z y of every column, its fit sum (S(t_i) - g_i)^2 and its
    smoothness mu c^T P c (compiled; shapes as in :func:`_reduce_and_step`)."""
    n_cols, n_ctrl = x.shape
    for c in range(n_cols):
        t = timing[c]
        for i in range(n_ctrl):
            s = x0[c, i]
            for j in range(y.shape[1]):
                s += null[t, i, j] * y[c, j]
            x[c, i] = s
        e = 0.0
        for k in range(goal.shape[1]):
            s = -goal[c, k]
            for i in range(n_ctrl):
                s += b_targets[t, k, i] * x[c, i]
            e += s * s
        fit[c] = e
        q = 0.0
        for i in range(n_ctrl):
            s = 0.0
            for j in range(n_ctrl):
                s += gram[t, i, j] * x[c, j]
            q += s * x[c, i]
        smooth[c] = mu[t] * q


def solve_stacked_problems(
    problems: Sequence[Targets],
    configs: Sequence[SynthesisConfig],
    gammas: Sequence[np.ndarray],
    st: StackedStructures,
    which: np.ndarray,
    on_infeasible: Callable[[int, int], Exception],
) -> list:
    """Solve every PC of ``problems`` and return their results.

    ``which[b]`` is the stack entry holding problem b's timing; ``gammas[b]`` is its numeric
    gamma per PC (NaN = off); ``on_infeasible(b, pc)`` makes the exception put in the place of a
    problem with an infeasible column.
    """
    sol = solve_stacked_columns(problems, configs, gammas, st, which)
    first, infeasible, status = sol.first, sol.infeasible, sol.status
    objective = sol.fit + sol.smoothness
    fit, smooth, gamma, steps = sol.fit, sol.smoothness, sol.gamma, sol.iterations
    start_v, end_v = sol.start_value, sol.end_value
    constraints = {k: c.constraints for k, c in {id(c): c for c in configs}.items()}

    out: list = []
    kv = st.knot_vector[which]
    x_t = np.ascontiguousarray(sol.x.T)
    for b, (tg, cfg) in enumerate(zip(problems, configs)):
        lo_c, hi_c = first[b], first[b + 1]
        if True in infeasible[lo_c:hi_c]:
            out.append(on_infeasible(b, infeasible[lo_c:hi_c].index(True)))
            continue
        pc_status = tuple(status[lo_c:hi_c])
        out.append(
            SynthesisResult(
                knots=kv[b],
                degree=3,
                control_points=x_t[:, lo_c:hi_c].copy(),
                status=pc_status[0]
                if hi_c - lo_c == 1
                else next((s for s in pc_status if s != "optimal"), "optimal"),
                pc_status=pc_status,
                objective=objective[lo_c:hi_c],
                fit=fit[lo_c:hi_c],
                smoothness=smooth[lo_c:hi_c],
                gamma=gamma[lo_c:hi_c],
                mu=cfg.mu,
                constraints=constraints[id(cfg)],
                solver=SOLVER_NAME,
                targets=tg,
                config=cfg,
                start_value=start_v[lo_c:hi_c],
                end_value=end_v[lo_c:hi_c],
                iterations=steps[lo_c:hi_c],
            )
        )
    return out


def compile_synthesis() -> int:
    """Compile the stacked path's loops (or load them from numba's cache in ``__pycache__``):
    one small problem through :func:`solve_stacked_columns` and the per-structure steps.

    A fresh checkout compiles for a few seconds (4–5 s on a loaded 2-core machine); a later
    process loads the cache in a fraction of that. Tests and benchmarks call this before
    anything is timed. Returns the number of functions compiled (0: all from the cache).
    """
    from numba.core.registry import CPUDispatcher

    targets = Targets(
        np.array([0.2, 0.4]), np.zeros(2), np.full(2, -1.0), np.ones(2), start_s=0.0, end_s=0.6
    )
    config = SynthesisConfig(gamma=10.0)
    st, _, which = build_stacked([targets], [config])
    solve_stacked_columns([targets], [config], [np.array([10.0])], st, which)
    fac = active_set.factors(st.hess_y[0], st.g_rows[0])
    m = st.g_rows.shape[1]
    active_set.solve_stacked(
        fac,
        np.zeros(1, np.int64),
        np.ones((1, st.hess_y.shape[1])),
        -np.ones((1, m)),
        np.ones((1, m)),
    )
    loops = [
        f
        for mod in (active_set, __import__(__name__, fromlist=["_"]))
        for f in vars(mod).values()
        if isinstance(f, CPUDispatcher)
    ]
    return sum(sum(f.stats.cache_misses.values()) for f in loops)

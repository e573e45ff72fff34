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
    y, certified, steps = active_set.solve_stacked(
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

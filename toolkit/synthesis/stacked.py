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

from . import active_set, bspline, loops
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
    loops.timing_matrices(kv, knots, at_knot, h**3, mu, b_t, d2_k, gram, hess)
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
    sel = slice(None) if use.all() else np.flatnonzero(use)  # (views, not copies, if all)
    g_kept = np.ascontiguousarray(g[sel][:, kept] / g_norm[sel][:, kept, None])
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
            g_scale=np.ascontiguousarray(g_norm[sel][:, kept]),
            kept=kept,
            knot_in_segment=seg[sel],
        ),
        use,
    )


def _boundary_values(configs, name: str, centre: np.ndarray, n_pcs: np.ndarray) -> np.ndarray:
    """Start or end value (``name``) of every column: the setting, or ``centre`` (C,), the
    column's centre there."""
    out = centre.copy()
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
    control points, fit and smoothness) is compiled (:func:`~.loops.reduce_and_step`,
    :func:`~.loops.recover`): loops over the columns that index their timing's matrices, instead of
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
    # C order for every array of the compiled loops: another layout is another compilation
    goal = np.ascontiguousarray(goal)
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
    start_v = _boundary_values(configs, "start_value", centre[:, 0], n_pcs)
    end_v = _boundary_values(configs, "end_value", centre[:, -1], n_pcs)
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
    loops.reduce_and_step(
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
        goal,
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
    loops.recover(timing, st.null, st.b_targets, st.gram, st.mu, goal, x0, y, x, fit, smooth)
    infeasible = ((fixed_violation > FEASIBILITY_TOL) | (flags == -1)).tolist()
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
    constraints = {k: c.constraints for k, c in {id(c): c for c in configs}.items()}
    n_prob, n_ctrl = len(problems), sol.x.shape[1]
    p = first[1] if n_prob else 0
    if p and first == list(range(0, first[-1] + 1, p)):  # p PCs each: views made in C
        per = lambda a: list(a.reshape(n_prob, p, *a.shape[1:]))  # noqa: E731
        x_of = list(np.ascontiguousarray(sol.x.reshape(n_prob, p, n_ctrl).transpose(0, 2, 1)))
        status_of = [tuple(status[lo : lo + p]) for lo in range(0, len(status), p)]
        bad_of = infeasible if p == 1 else [True in infeasible[lo : lo + p] for lo in first[:-1]]
    else:
        per = lambda a: [a[first[b] : first[b + 1]] for b in range(n_prob)]  # noqa: E731
        x_t = sol.x.T
        x_of = [x_t[:, lo : first[b + 1]].copy() for b, lo in enumerate(first[:-1])]
        status_of = [tuple(status[lo : first[b + 1]]) for b, lo in enumerate(first[:-1])]
        bad_of = [True in infeasible[lo : first[b + 1]] for b, lo in enumerate(first[:-1])]
    fields = zip(
        *(
            per(a)
            for a in (
                sol.fit + sol.smoothness,
                sol.fit,
                sol.smoothness,
                sol.gamma,
                sol.start_value,
                sol.end_value,
                sol.iterations,
            )
        )
    )
    kv = list(st.knot_vector[which])
    out: list = []
    for b, (tg, cfg, bad, pc_status, x, (obj, fit, smooth, gamma, start, end, steps)) in enumerate(
        zip(problems, configs, bad_of, status_of, x_of, fields)
    ):
        if bad:
            lo = first[b]
            out.append(on_infeasible(b, infeasible[lo : first[b + 1]].index(True)))
            continue
        out.append(
            SynthesisResult(
                knots=kv[b],
                degree=3,
                control_points=x,
                status=pc_status[0]
                if len(pc_status) == 1
                else next((s for s in pc_status if s != "optimal"), "optimal"),
                pc_status=pc_status,
                objective=obj,
                fit=fit,
                smoothness=smooth,
                gamma=gamma,
                mu=cfg.mu,
                constraints=constraints[id(cfg)],
                solver=SOLVER_NAME,
                targets=tg,
                config=cfg,
                start_value=start,
                end_value=end,
                iterations=steps,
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
    compiled = [f for f in vars(loops).values() if isinstance(f, CPUDispatcher)]
    return sum(sum(f.stats.cache_misses.values()) for f in compiled)

"""The synthesis' compiled loops (numba), in one module.

* :func:`timing_matrices`: the basis, Gram and Hessian matrices of a stack of timings
  (:mod:`toolkit.synthesis.stacked`);
* :func:`reduce_and_step`: every column's reduced QP (:func:`toolkit.synthesis.problem.reduce`)
  and its certified active-set steps; :func:`recover`: its control points, fit and smoothness;
* :func:`certified_steps`: the certified active-set steps of :mod:`toolkit.synthesis.active_set`
  alone (the per-structure path), with the LU factorisation they use.

Why one module: numba's cache of a function is invalidated by changes to that function's own
source file only, so a cached function calling a compiled one of another module would go on
running its stale copy after that module changed.

Everything here is compiled; shapes and meanings are in the docstrings of the callers. No
slice assignment of arrays (``a[i, :] = b``): numba then compiles the formatting of its
shape-mismatch error, seconds of compilation for nothing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: largest violation of a unit-norm row accepted as feasible: absolute, plus relative to the
#: bound (acceleration bounds reach 1e5, where rounding alone is ~1e-11)
PRIMAL_TOL, PRIMAL_RTOL = 1e-12, 1e-14
#: a multiplier of the wrong sign smaller than this (relative to the column's largest) is zero
DUAL_TOL = 1e-10


@njit(cache=True, error_model="numpy")
def _lu_factor(a, piv, a_n):  # pragma: no cover
    """LU with partial pivoting of ``a[:a_n, :a_n]`` in place (as LAPACK's getrf), the row
    swaps in ``piv``; False at an exactly zero pivot (a dependent working set)."""
    for k in range(a_n):
        p = k
        big = abs(a[k, k])
        for i in range(k + 1, a_n):
            if abs(a[i, k]) > big:
                big = abs(a[i, k])
                p = i
        piv[k] = p
        if big == 0.0:
            return False
        if p != k:
            for j in range(a_n):
                a[k, j], a[p, j] = a[p, j], a[k, j]
        inv = 1.0 / a[k, k]
        for i in range(k + 1, a_n):
            a[i, k] *= inv
            lik = a[i, k]
            if lik != 0.0:
                for j in range(k + 1, a_n):
                    a[i, j] -= lik * a[k, j]
    return True


@njit(cache=True, error_model="numpy")
def _lu_solve(a, piv, b, a_n):  # pragma: no cover
    """Solve with the factors of :func:`_lu_factor`; ``b[:a_n]`` becomes the solution."""
    for k in range(a_n):
        p = piv[k]
        if p != k:
            b[k], b[p] = b[p], b[k]
    for i in range(1, a_n):
        s = b[i]
        for j in range(i):
            s -= a[i, j] * b[j]
        b[i] = s
    for i in range(a_n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, a_n):
            s -= a[i, j] * b[j]
        b[i] = s / a[i, i]


@njit(cache=True, error_model="numpy")
def certified_steps(
    hinv, w, mm, timing, f, lower, upper, max_steps, y, certified, steps
):  # pragma: no cover
    """The steps of the module docstring for every column; fills ``y``, ``certified`` and
    ``steps`` (see :func:`solve_stacked` for the shapes)."""
    n_cols, m = lower.shape
    n = f.shape[1]
    y_u = np.empty(n)
    gu = np.empty(m)
    gy = np.empty(m)
    tol = np.empty(m)
    bound = np.empty(m)
    lam = np.empty(m)
    state = np.empty(m, np.int8)  # +1 at the upper bound, -1 at the lower, 0 free
    act = np.empty(m, np.int64)
    sub = np.empty((m, m))
    piv = np.empty(m, np.int64)
    rhs = np.empty(m)
    res = np.empty(m)
    for c in range(n_cols):
        t = timing[c]
        for i in range(n):
            s = 0.0
            for j in range(n):
                s -= hinv[t, i, j] * f[c, j]
            y_u[i] = s
        violated = False
        for r in range(m):
            s = 0.0
            for j in range(n):
                s -= w[t, r, j] * f[c, j]  # G y_u = -G H^-1 f
            gu[r] = s
            lo, hi = lower[c, r], upper[c, r]
            tol[r] = PRIMAL_TOL + PRIMAL_RTOL * max(
                abs(lo) if math.isfinite(lo) else 0.0, abs(hi) if math.isfinite(hi) else 0.0
            )
            if s > hi + tol[r]:
                state[r] = 1
                violated = True
            elif s < lo - tol[r]:
                state[r] = -1
                violated = True
            else:
                state[r] = 0
        if not violated:
            for j in range(n):
                y[c, j] = y_u[j]
            certified[c] = True
            steps[c] = 0
            continue
        for step in range(1, max_steps + 1):
            a_n = 0
            for r in range(m):
                if state[r] != 0:
                    act[a_n] = r
                    a_n += 1
                    bound[r] = upper[c, r] if state[r] > 0 else lower[c, r]
                lam[r] = 0.0
            for i in range(a_n):
                ri = act[i]
                rhs[i] = gu[ri] - bound[ri]
                for j in range(a_n):
                    sub[i, j] = mm[t, ri, act[j]]
            if not _lu_factor(sub, piv, a_n):
                break  # a dependent working set: left to the caller
            for i in range(a_n):
                res[i] = rhs[i]
            _lu_solve(sub, piv, rhs, a_n)
            # one step of iterative refinement: an ill-conditioned working set otherwise
            # leaves its rows off their bounds by more than PRIMAL_TOL, and the column stuck
            for i in range(a_n):
                ri = act[i]
                s = res[i]
                for j in range(a_n):
                    s -= mm[t, ri, act[j]] * rhs[j]
                res[i] = s
            _lu_solve(sub, piv, res, a_n)
            for i in range(a_n):
                rhs[i] += res[i]
            big = 0.0
            for i in range(a_n):
                lam[act[i]] = rhs[i]
                big = max(big, abs(rhs[i]))
            if not math.isfinite(big):
                break
            scale = DUAL_TOL * max(big, 1e-300)
            dual_bad = False
            primal_bad = False
            worst, worst_over = 0, -np.inf
            for r in range(m):
                s = gu[r]
                for i in range(a_n):
                    s -= mm[t, r, act[i]] * rhs[i]
                gy[r] = s
                if (state[r] > 0 and lam[r] < -scale) or (state[r] < 0 and lam[r] > scale):
                    dual_bad = True
                over = max(s - upper[c, r] - tol[r], lower[c, r] - tol[r] - s)
                if over > 0.0 or (state[r] != 0 and abs(s - bound[r]) > tol[r]):
                    primal_bad = True
                if over > worst_over:
                    worst, worst_over = r, over
            if not dual_bad and not primal_bad:
                for j in range(n):
                    s = y_u[j]
                    for i in range(a_n):
                        s -= rhs[i] * w[t, act[i], j]
                    y[c, j] = s
                certified[c] = True
                steps[c] = step
                break
            # one change at a time: drop the rows whose multiplier has the wrong sign, or else
            # add the most violated row at the bound it violates
            if dual_bad:
                for r in range(m):
                    if (state[r] > 0 and lam[r] < -scale) or (state[r] < 0 and lam[r] > scale):
                        state[r] = 0
            elif state[worst] != 0 or worst_over <= 0.0:
                break  # nothing to change (rounding keeps a row of the set off its bound)
            elif gy[worst] - upper[c, worst] - tol[worst] > 0.0:
                state[worst] = 1
            else:
                state[worst] = -1


@njit(cache=True, error_model="numpy")
def timing_matrices(kv, knots, at_knot, h3, mu, b_t, d2_k, gram, hess):  # pragma: no cover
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
    btb = np.empty((n_ctrl, n_ctrl))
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
        # D2^T (M D2) and B^T B over the few non-zero entries of each row (a cubic B-spline
        # row has at most 4, M D2 at most 6): the same products added in the same order of k
        # as the dense sums, whose other terms are exact zeros
        for i in range(n_ctrl):
            for j in range(n_ctrl):
                gram[b, i, j] = 0.0
                btb[i, j] = 0.0
        for k in range(n_knots):
            i0, i1 = _nonzero_span(d2_k[b, k])
            j0, j1 = _nonzero_span(md2[k])
            for i in range(i0, i1):
                v = d2_k[b, k, i]
                for j in range(j0, j1):
                    gram[b, i, j] += v * md2[k, j]
        for k in range(len(at_knot)):
            i0, i1 = _nonzero_span(b_t[b, k])
            for i in range(i0, i1):
                v = b_t[b, k, i]
                for j in range(i0, i1):
                    btb[i, j] += v * b_t[b, k, j]
        for i in range(n_ctrl):
            for j in range(n_ctrl):
                gram[b, i, j] *= h3[b]
                hess[b, i, j] = 2.0 * (btb[i, j] + mu[b] * gram[b, i, j])


@njit(cache=True, error_model="numpy")
def _nonzero_span(row):  # pragma: no cover
    """First and one past the last index of the non-zero entries of ``row`` (0, 0 if none)."""
    lo, hi = 0, 0
    for j in range(len(row)):
        if row[j] != 0.0:
            if hi == 0:
                lo = j
            hi = j + 1
    return lo, hi


@njit(cache=True, error_model="numpy")
def reduce_and_step(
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
):  # pragma: no cover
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
    certified_steps(hinv, w, mm, timing, f, red_lo, red_hi, max_steps, y, certified, steps)


@njit(cache=True, error_model="numpy")
def recover(timing, null, b_targets, gram, mu, goal, x0, y, x, fit, smooth):  # pragma: no cover
    """Control points x = x0 + Z y of every column, its fit sum (S(t_i) - g_i)^2 and its
    smoothness mu c^T P c (shapes as in :func:`reduce_and_step`)."""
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

"""Many small reduced QPs at once: a primal-dual active-set method with a KKT certificate, compiled.

Each column ``b`` is the strictly convex QP of :mod:`toolkit.synthesis.problem` after the
equalities are eliminated::

    minimise 1/2 y^T H y + f^T y    subject to  lo <= G y <= hi      (G: unit-norm rows)

Its optimum is unique, and a point that meets the KKT conditions *is* that optimum. So instead of
one active-set solver call per column (daqp; tens of µs of Python and set-up each), one compiled
loop (numba) walks every column of a stack through the same steps:

* with ``W = G H^-1`` and ``M = G H^-1 G^T`` (one factorisation per timing), the working set A
  (rows at their upper or lower bound) gives the multipliers from ``M_AA l_A = G_A y_u - b_A``
  (``y_u = -H^-1 f``; an ``a x a`` LU with partial pivoting) and ``y = y_u - W_A^T l_A``;
* the working set starts as every row the unconstrained minimiser violates and then changes
  one step at a time, as in a dual active-set method: the rows whose multiplier has the wrong
  sign leave, or else the most violated row joins at the bound it violates;
* a column is *certified* when no row is violated by more than ``PRIMAL_TOL``, every row of
  the working set is at its bound (within the same tolerance) and every multiplier has the sign
  of its bound (``DUAL_TOL``); stationarity ``H y + f + G^T l = 0`` holds by construction, so
  the point meets the KKT conditions and is the exact optimum, the one daqp finds within both
  solvers' tolerances.

Columns not certified within ``MAX_STEPS`` steps (cycling, degenerate working sets: an exactly
zero pivot, infeasible problems) are left to the caller, who solves them one by one with daqp;
nothing is ever accepted without the certificate. (The steps are those the NumPy implementation
before this one took with stacked arrays, ten at most; compiled, a step costs well under a µs
a column, so more of them are allowed and fewer columns go to daqp.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

#: largest violation of a unit-norm row accepted as feasible: absolute, plus relative to the
#: bound (acceleration bounds reach 1e5, where rounding alone is ~1e-11)
PRIMAL_TOL, PRIMAL_RTOL = 1e-12, 1e-14
#: a multiplier of the wrong sign smaller than this (relative to the column's largest) is zero
DUAL_TOL = 1e-10
MAX_STEPS = 40


@dataclass
class Factors:
    """What the steps need of each timing's QP, stacked: ``hinv`` (T, n, n) = H^-1,
    ``w`` (T, m, n) = G H^-1, ``mm`` (T, m, m) = G H^-1 G^T."""

    hinv: np.ndarray
    w: np.ndarray
    mm: np.ndarray


def factors(hess_y: np.ndarray, g_rows: np.ndarray) -> Factors:
    """:class:`Factors` of stacked (T, n, n) Hessians and (T, m, n) rows (or unstacked 2-D)."""
    hinv = np.linalg.inv(hess_y)
    hinv = 0.5 * (hinv + np.swapaxes(hinv, -1, -2))
    w = g_rows @ hinv
    mm = w @ np.swapaxes(g_rows, -1, -2)
    mm = 0.5 * (mm + np.swapaxes(mm, -1, -2))
    if mm.ndim == 2:
        hinv, w, mm = hinv[None], w[None], mm[None]
    return Factors(np.ascontiguousarray(hinv), np.ascontiguousarray(w), np.ascontiguousarray(mm))


def solve_stacked(
    fac: Factors,
    timing: np.ndarray,
    f: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    max_steps: int = MAX_STEPS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve C reduced QPs.

    Parameters
    ----------
    fac : :class:`Factors` of T timings.
    timing : (C,) int, the timing of each column (an index into ``fac``).
    f : (C, n) linear terms; lower, upper : (C, m) row bounds (+-inf = free).
    max_steps : working-set changes allowed before a column is left to the caller.

    Returns
    -------
    y : (C, n) solutions (meaningful where certified); certified : (C,) bool; steps : (C,) int.
    """
    n_cols = len(f)
    y = np.zeros((n_cols, fac.hinv.shape[1]))
    certified = np.zeros(n_cols, np.bool_)
    steps = np.zeros(n_cols, np.int64)
    certified_steps(
        fac.hinv,
        fac.w,
        fac.mm,
        np.ascontiguousarray(timing, np.int64),
        np.ascontiguousarray(f, float),
        np.ascontiguousarray(lower, float),
        np.ascontiguousarray(upper, float),
        int(max_steps),
        y,
        certified,
        steps,
    )
    return y, certified, steps


@njit(cache=True, error_model="numpy")
def _lu_solve(a, b, a_n):  # pragma: no cover  (compiled)
    """Solve ``a[:a_n, :a_n] x = b[:a_n]`` in place (b becomes x) by LU with partial pivoting,
    as LAPACK's gesv; False (and a and b spoilt) at an exactly zero pivot."""
    for k in range(a_n):
        p = k
        big = abs(a[k, k])
        for i in range(k + 1, a_n):
            if abs(a[i, k]) > big:
                big = abs(a[i, k])
                p = i
        if big == 0.0:
            return False
        if p != k:
            for j in range(a_n):
                a[k, j], a[p, j] = a[p, j], a[k, j]
            b[k], b[p] = b[p], b[k]
        inv = 1.0 / a[k, k]
        for i in range(k + 1, a_n):
            lik = a[i, k] * inv
            if lik != 0.0:
                for j in range(k + 1, a_n):
                    a[i, j] -= lik * a[k, j]
                b[i] -= lik * b[k]
    for k in range(a_n - 1, -1, -1):
        s = b[k]
        for j in range(k + 1, a_n):
            s -= a[k, j] * b[j]
        b[k] = s / a[k, k]
    return True


@njit(cache=True, error_model="numpy")
def certified_steps(
    hinv, w, mm, timing, f, lower, upper, max_steps, y, certified, steps
):  # pragma: no cover  (compiled)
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
    rhs = np.empty(m)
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
            if not _lu_solve(sub, rhs, a_n):
                break  # a dependent working set: left to the caller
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
            elif gy[worst] - upper[c, worst] - tol[worst] > 0.0:
                state[worst] = 1
            elif lower[c, worst] - tol[worst] - gy[worst] > 0.0:
                state[worst] = -1

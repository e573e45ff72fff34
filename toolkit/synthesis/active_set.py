"""Many small reduced QPs at once: a batched primal-dual active-set method with a KKT certificate.

Each column ``b`` is the strictly convex QP of :mod:`toolkit.synthesis.problem` after the
equalities are eliminated::

    minimise 1/2 y^T H y + f^T y    subject to  lo <= G y <= hi      (G: unit-norm rows)

Its optimum is unique, and a point that meets the KKT conditions *is* that optimum. So instead of
one active-set solver call per column (daqp; tens of µs of Python and set-up each), every column
of a stack takes the same few steps together, as stacked NumPy/LAPACK operations:

* with ``W = G H^-1`` and ``M = G H^-1 G^T`` (one factorisation per timing), the working set A
  (rows at their upper or lower bound) gives the multipliers from ``M_AA l_A = G_A y_u - b_A``
  (``y_u = -H^-1 f``) and ``y = y_u - W_A^T l_A``: one stacked ``np.linalg.solve`` per step,
  the rows outside A replaced by identity rows so that every column has the same shape;
* the working set changes one step at a time, as in a dual active-set method: starting from
  the unconstrained minimiser, the rows whose multiplier has the wrong sign leave, or else the
  most violated row joins at the bound it violates;
* a column is *certified* when no row is violated by more than ``PRIMAL_TOL``, every row of
  the working set is at its bound (within the same tolerance) and every multiplier has the sign
  of its bound (``DUAL_TOL``); stationarity ``H y + f + G^T l = 0`` holds by construction, so
  the point meets the KKT conditions and is the exact optimum, the one daqp finds within both
  solvers' tolerances.

Columns not certified within ``MAX_STEPS`` steps (cycling, degenerate working sets, infeasible
problems) are left to the caller, who solves them one by one with daqp; nothing is ever
accepted without the certificate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: largest violation of a unit-norm row accepted as feasible: absolute, plus relative to the
#: bound (acceleration bounds reach 1e5, where rounding alone is ~1e-11)
PRIMAL_TOL, PRIMAL_RTOL = 1e-12, 1e-14
#: a multiplier of the wrong sign smaller than this (relative to the column's largest) is zero
DUAL_TOL = 1e-10
MAX_STEPS = 10


@dataclass
class Factors:
    """What the steps need of each column's QP, stacked: ``hinv`` (B, n, n) = H^-1,
    ``w`` (B, m, n) = G H^-1, ``mm`` (B, m, m) = G H^-1 G^T. B = 1 broadcasts to every column."""

    hinv: np.ndarray
    w: np.ndarray
    mm: np.ndarray


def factors(hess_y: np.ndarray, g_rows: np.ndarray) -> Factors:
    """:class:`Factors` of stacked (B, n, n) Hessians and (B, m, n) rows (or unstacked 2-D)."""
    hinv = np.linalg.inv(hess_y)
    hinv = 0.5 * (hinv + np.swapaxes(hinv, -1, -2))
    w = g_rows @ hinv
    mm = w @ np.swapaxes(g_rows, -1, -2)
    mm = 0.5 * (mm + np.swapaxes(mm, -1, -2))
    if mm.ndim == 2:
        hinv, w, mm = hinv[None], w[None], mm[None]
    return Factors(hinv, w, mm)


def _multipliers(mm: np.ndarray, act: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve the working-set systems of every column; NaN for a singular one."""
    both = act[:, :, None] & act[:, None, :]
    a = np.where(both, mm, 0.0)
    idx = np.arange(act.shape[1])
    a[:, idx, idx] = np.where(act, a[:, idx, idx], 1.0)
    try:
        return np.linalg.solve(a, rhs[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:  # a dependent working set somewhere: column by column
        out = np.full(rhs.shape, np.nan)
        for b in range(len(a)):
            try:
                out[b] = np.linalg.solve(a[b], rhs[b])
            except np.linalg.LinAlgError:
                pass
        return out


def solve_stacked(
    fac: Factors, g_rows: np.ndarray, f: np.ndarray, lower: np.ndarray, upper: np.ndarray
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
    y_u = -np.einsum("bij,bj->bi", fac.hinv, f) if len(fac.hinv) > 1 else -f @ fac.hinv[0]
    gy_u = np.einsum("bij,bj->bi", g_rows, y_u) if len(g_rows) > 1 else y_u @ g_rows[0].T
    mm = np.broadcast_to(fac.mm, (n_cols, m, m))
    tol = PRIMAL_TOL + PRIMAL_RTOL * np.maximum(
        np.abs(np.where(np.isfinite(lower), lower, 0.0)),
        np.abs(np.where(np.isfinite(upper), upper, 0.0)),
    )
    at_up = gy_u > upper + tol
    at_lo = gy_u < lower - tol
    y = y_u.copy()
    certified = ~(at_up | at_lo).any(axis=1)
    steps = np.zeros(n_cols, int)
    todo = np.flatnonzero(~certified)
    for step in range(1, MAX_STEPS + 1):
        if not len(todo):
            break
        act = at_up[todo] | at_lo[todo]
        bound = np.where(at_up[todo], upper[todo], np.where(at_lo[todo], lower[todo], 0.0))
        rhs = np.where(act, gy_u[todo] - bound, 0.0)
        sub_mm = mm[todo] if len(fac.mm) > 1 else np.broadcast_to(fac.mm[0], (len(todo), m, m))
        lam = _multipliers(sub_mm, act, rhs)
        lam = np.where(act, lam, 0.0)
        gy = gy_u[todo] - np.einsum("bij,bj->bi", sub_mm, lam)
        lo_t, up_t, tol_t = lower[todo], upper[todo], tol[todo]
        ok_lam = np.isfinite(lam).all(axis=1)
        scale = DUAL_TOL * np.maximum(np.abs(lam).max(axis=1, initial=0.0), 1e-300)[:, None]
        dual_bad = (at_up[todo] & (lam < -scale)) | (at_lo[todo] & (lam > scale))
        # every row within its bounds, and a row with a multiplier exactly at its bound: with
        # y = y_u - W^T l stationarity holds by construction, so this completes the KKT check
        primal_bad = (gy > up_t + tol_t) | (gy < lo_t - tol_t)
        primal_bad |= act & (np.abs(gy - bound) > tol_t)
        done = ok_lam & ~dual_bad.any(axis=1) & ~primal_bad.any(axis=1)
        fin = todo[done]
        if len(fin):
            w = fac.w[fin] if len(fac.w) > 1 else fac.w[0]
            lam_f = lam[done]
            y[fin] = y_u[fin] - (np.einsum("bij,bi->bj", w, lam_f) if w.ndim == 3 else lam_f @ w)
            certified[fin] = True
            steps[fin] = step
        keep = ~done & ok_lam
        # one change at a time, as in a dual active-set method: drop the rows whose multiplier
        # has the wrong sign, or else add the most violated row at the bound it violates
        over_up, over_lo = gy - up_t - tol_t, lo_t - tol_t - gy
        worst = np.argmax(np.maximum(over_up, over_lo), axis=1)
        drop = dual_bad.any(axis=1)
        new_up, new_lo = at_up[todo] & ~dual_bad, at_lo[todo] & ~dual_bad
        add = np.flatnonzero(~drop)
        new_up[add, worst[add]] |= over_up[add, worst[add]] > 0
        new_lo[add, worst[add]] |= over_lo[add, worst[add]] > 0
        at_up[todo[keep]] = new_up[keep]
        at_lo[todo[keep]] = new_lo[keep]
        todo = todo[keep]
    return y, certified, steps

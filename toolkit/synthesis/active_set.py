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

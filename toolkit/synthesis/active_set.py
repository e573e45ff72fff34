"""Many small reduced QPs at once: a primal-dual active-set method with a KKT certificate, compiled.

Each column ``b`` is the strictly convex QP of :mod:`toolkit.synthesis.problem` after the
equalities are eliminated::

    minimise 1/2 y^T H y + f^T y    subject to  lo <= G y <= hi      (G: unit-norm rows)

Its optimum is unique, and a point that meets the KKT conditions *is* that optimum. So instead of
one active-set solver call per column (daqp; tens of µs of Python and set-up each), one compiled
loop (numba) walks every column of a stack through the same steps:

* with ``W = G H^-1`` and ``M = G H^-1 G^T`` (one factorisation per timing), the working set A
  (rows at their upper or lower bound) gives the multipliers from ``M_AA l_A = G_A y_u - b_A``
  (``y_u = -H^-1 f``; an ``a x a`` LU with partial pivoting and one step of iterative
  refinement) and ``y = y_u - W_A^T l_A``;
* the working set starts as every row the unconstrained minimiser violates and then changes
  one step at a time, as in a dual active-set method: the rows whose multiplier has the wrong
  sign leave, or else the most violated row joins at the bound it violates;
* a column is *certified* when no row is violated by more than ``PRIMAL_TOL``, every row of
  the working set is at its bound (within the same tolerance) and every multiplier has the sign
  of its bound (``DUAL_TOL``); stationarity ``H y + f + G^T l = 0`` holds by construction, so
  the point meets the KKT conditions and is the exact optimum, the one daqp finds within both
  solvers' tolerances.

Columns not certified within ``MAX_STEPS`` steps (cycling, degenerate working sets: an exactly
zero pivot, a set whose rows rounding keeps off their bounds, infeasible problems) are left to
the caller, who solves them one by one with daqp; nothing is ever accepted without the
certificate. The steps are those the NumPy implementation before this one took with stacked
arrays (ten at most, without the refinement); compiled (:mod:`toolkit.synthesis.loops`), a step
costs about a µs a column, so more are allowed and fewer columns go to daqp (73 of the
benchmark's 1104 instead of 142). The two take the same steps until a working set holds more
rows than unknowns: each then solves its singular system its own way, and their paths part.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import loops

#: the certificate's tolerances (see :mod:`toolkit.synthesis.loops`)
PRIMAL_TOL, PRIMAL_RTOL, DUAL_TOL = loops.PRIMAL_TOL, loops.PRIMAL_RTOL, loops.DUAL_TOL
MAX_STEPS = 25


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
    loops.certified_steps(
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

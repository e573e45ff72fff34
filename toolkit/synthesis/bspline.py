"""Cubic non-uniform B-splines: knot placement, basis matrices and the exact ∫S''² Gram matrix.

Knot placement (documented in docs/synthesis.md)
------------------------------------------------
The curve lives on ``[start_s, end_s]``. Its *breakpoints* are the domain ends and every target
instant inside the domain. Between consecutive breakpoints ``knots_per_gap`` further knots are
placed at equal fractions of the gap (default 2, at 1/3 and 2/3). The knot vector is clamped
(the domain ends repeated ``degree + 1`` times), so ``S(start_s)`` is the first control point.

Why interior knots: S'' of a cubic spline is piecewise linear between knots. With knots only at
the targets, zero acceleration at every target (Eq. 2.7) would force S'' ≡ 0 on every gap;
with two free knots per gap each gap keeps two acceleration degrees of freedom, enough to meet
the boundary conditions of Table 1 and still pass through (or near) every target.

Because S'' is linear between knots, bounding S'' at the knots bounds it everywhere
(Eqs. 2.5, 2.6); the acceleration rows of the QP are therefore evaluated at the knots only.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import BSpline

DEGREE = 3


def breakpoints(times_s: np.ndarray, start_s: float, end_s: float) -> np.ndarray:
    """Domain ends plus the target instants strictly inside, sorted, shape ``(n_break,)`` s."""
    inner = times_s[(times_s > start_s) & (times_s < end_s)]
    return np.concatenate(([start_s], inner, [end_s]))


def knots_from_breakpoints(b: np.ndarray, knots_per_gap: int = 2) -> np.ndarray:
    """Breakpoints ``(..., n_break)`` and ``knots_per_gap`` knots at equal fractions of every
    gap between them: the distinct knots ``(..., (n_break - 1) (knots_per_gap + 1) + 1)``."""
    frac = np.arange(knots_per_gap + 1) / (knots_per_gap + 1)  # 0, 1/3, 2/3
    knots = b[..., :-1, None] + np.diff(b, axis=-1)[..., None] * frac
    return np.concatenate((knots.reshape(*b.shape[:-1], -1), b[..., -1:]), axis=-1)


def place_knots(
    times_s: np.ndarray, start_s: float, end_s: float, knots_per_gap: int = 2
) -> np.ndarray:
    """Distinct knot positions (breakpoints and the knots between them), shape ``(n_knots,)`` s."""
    b = breakpoints(np.asarray(times_s, float), float(start_s), float(end_s))
    return knots_from_breakpoints(b, knots_per_gap)


def clamped_knot_vector(knots: np.ndarray, degree: int = DEGREE) -> np.ndarray:
    """Knot vector with the ends repeated ``degree + 1`` times, shape
    ``(..., n_knots + 2*degree)`` (leading dimensions: several knot sets at once)."""
    first = np.repeat(knots[..., :1], degree, axis=-1)
    last = np.repeat(knots[..., -1:], degree, axis=-1)
    return np.concatenate((first, knots, last), axis=-1)


def n_control_points(knot_vector: np.ndarray, degree: int = DEGREE) -> int:
    return knot_vector.shape[-1] - degree - 1


def _spans(kv: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Index of the last knot <= x (``searchsorted(..., side="right") - 1``), per stack."""
    if kv.ndim == 1:
        return np.searchsorted(kv, x, side="right") - 1
    return (x[..., :, None] >= kv[..., None, :]).sum(axis=-1) - 1


def _basis_degree(kv: np.ndarray, x: np.ndarray, q: int, last_span: int) -> np.ndarray:
    """All degree-q B-splines on knot vector ``kv`` (..., L) at ``x`` (..., P):
    (..., P, L - q - 1).

    Vectorised Cox–de Boor recursion; half-open spans except ``last_span`` (the last non-empty
    one), which is closed so that the right end of the domain is included.
    """
    n_int = kv.shape[-1] - 1
    span = np.minimum(_spans(kv, x), last_span)
    out = (span[..., None] == np.arange(n_int)).astype(float)
    xc = x[..., :, None]
    kvr = kv[..., None, :]
    for d in range(1, q + 1):
        nb = n_int - d
        inv1, inv2 = _inverse_spans(kv, d, nb)
        out = ((xc - kvr[..., :nb]) * inv1) * out[..., :nb] + (
            (kvr[..., d + 1 : d + 1 + nb] - xc) * inv2
        ) * out[..., 1 : nb + 1]
    return out


def _inverse_spans(kv: np.ndarray, q: int, nb: int):
    """1/(u[i+q] - u[i]) and 1/(u[i+q+1] - u[i+1]) for i < nb, 0 where the span is empty;
    shape (..., 1, nb) to broadcast over the evaluation points."""
    den = kv[..., q:] - kv[..., : kv.shape[-1] - q]
    inv = np.divide(1.0, den, out=np.zeros(den.shape), where=den > 0)[..., None, :]
    return inv[..., :nb], inv[..., 1 : nb + 1]


def basis(
    knot_vector: np.ndarray, x: np.ndarray, derivative: int = 0, degree: int = DEGREE
) -> np.ndarray:
    """Basis functions (or their derivatives) at ``x``: shape ``(len(x), n_ctrl)``.

    ``S^(d)(x) = basis(knot_vector, x, d) @ control_points``. Exact: degree p-d values, then
    ``N^(k)_{i,q} = q (N^(k-1)_{i,q-1} / (u_{i+q}-u_i) - N^(k-1)_{i+1,q-1} / (u_{i+q+1}-u_{i+1}))``
    up to degree p. At the right end of the domain the left limit is used; ``x`` is clipped to
    the domain. Several knot vectors at once: ``knot_vector`` (B, L) and ``x`` (B, P) give
    (B, P, n_ctrl).
    """
    kv = np.asarray(knot_vector, float)
    x = np.asarray(x, float)
    x = np.atleast_1d(x) if kv.ndim == 1 else x
    x = np.clip(x, kv[..., :1], kv[..., -1:])
    out = _basis_degree(kv, x, degree - derivative, kv.shape[-1] - degree - 2)
    for q in range(degree - derivative + 1, degree + 1):
        nb = kv.shape[-1] - q - 1
        inv1, inv2 = _inverse_spans(kv, q, nb)
        out = q * (out[..., :nb] * inv1 - out[..., 1 : nb + 1] * inv2)
    return out


def accel_gram(knots: np.ndarray, d2_at_knots: np.ndarray) -> np.ndarray:
    """Exact ``∫ S''(t)² dt = c^T P c`` for a cubic spline: ``P`` shape ``(n_ctrl, n_ctrl)``.

    S'' is linear on each knot interval of length h with end values p, q, so the integral there
    is ``h (p² + p q + q²) / 3``: the linear-element mass matrix ``M`` between the values at the
    knots, ``P = D2^T M D2`` with ``D2 = d2_at_knots`` (rows: distinct knots). Leading
    dimensions (several knot sets) are kept: knots (..., K), d2 (..., K, n_ctrl).
    """
    h = np.diff(knots, axis=-1)[..., None]
    diag = np.zeros((*knots.shape, 1))
    diag[..., :-1, :] += h / 3.0
    diag[..., 1:, :] += h / 3.0
    md2 = diag * d2_at_knots
    md2[..., :-1, :] += h / 6.0 * d2_at_knots[..., 1:, :]
    md2[..., 1:, :] += h / 6.0 * d2_at_knots[..., :-1, :]
    return np.swapaxes(d2_at_knots, -1, -2) @ md2


def evaluate(
    knot_vector: np.ndarray,
    control_points: np.ndarray,
    t: np.ndarray,
    derivative: int = 0,
    degree: int = DEGREE,
) -> np.ndarray:
    """Evaluate a spline with control points ``(n_ctrl, n_pcs)`` at ``t`` ``(n,)``: ``(n, n_pcs)``.

    Outside the domain the curve is at rest: the boundary value, with zero derivatives.
    """
    t = np.asarray(t, float)
    lo, hi = knot_vector[0], knot_vector[-1]
    # construct_fast: the checks of BSpline() cost more than evaluating a take's curves; the
    # knots are clamped and nondecreasing by construction (knots_from_breakpoints)
    spl = BSpline.construct_fast(
        np.asarray(knot_vector, float), np.asarray(control_points, float), degree, extrapolate=False
    )
    if derivative:
        spl = spl.derivative(derivative)
    out = spl(np.clip(t, lo, hi))
    if derivative:
        out[(t < lo) | (t > hi)] = 0.0
    return out

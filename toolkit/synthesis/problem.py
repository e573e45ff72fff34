"""Assembly of the synthesis QP (objective Eqs. 2.2/2.3 + mu∫S''², constraints Eqs. 2.4–2.7).

The unknowns are the control points c (n_ctrl,) of one PC's cubic B-spline. Everything that
depends only on the *timing* (target instants, domain, knots, which equality constraints are on,
mu) is built once in a :class:`Structure` and shared by every PC and every take with that timing;
what depends on the values (centres, ranges, gamma, lambdas, boundary values) is a column of a
:class:`Columns` block, so 7 PCs, or many takes, are just more columns.

Formulation (per column)::

    minimise   sum_i (B_i c - g_i)^2 + mu c^T P c          g_i = V_i + a_i k_i,
                                                          c^T P c = h³ ∫S''² dt (h: mean gap
                                                          between breakpoints, so mu is
                                                          independent of the speaking rate)
    subject to E c = e                                   boundary (Table 1), S''(t_i) = 0 (2.7)
               lo_i <= B_i c <= hi_i                      ranges (2.4)
               |D2_j c| <= b_j  at every knot j           b_j = min(gamma, lambda of the
                                                          segments [t_i, t_i+1] holding knot j)

The equalities are eliminated once per timing: c = E^+ e + Z y with Z an orthonormal basis of
null(E), leaving a strictly convex QP in y with two-sided inequality rows only. Those rows are
normalised to unit length (values and accelerations differ in scale by ~10^4).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from visemecap.errors import InputError

from . import bspline
from .model import SynthesisConfig, Targets

ZERO_ROW = 1e-9  # a row shorter than this (relative) is fixed by the equalities alone


@dataclass(eq=False)
class Structure:
    """Everything that depends on the timing only. Shapes: n targets, K distinct knots."""

    key: tuple
    times_s: np.ndarray  # (n,)
    knots: np.ndarray  # (K,) distinct knots
    knot_vector: np.ndarray  # (K + 6,) clamped
    mu: float
    boundary: bool
    zero_accel: bool
    b_targets: np.ndarray  # (n, n_ctrl) S(t_i)
    d2_knots: np.ndarray  # (K, n_ctrl) S''(knot_j)
    gram: np.ndarray  # (n_ctrl, n_ctrl) h³∫S''² = c^T P c (h: mean breakpoint gap)
    hessian: np.ndarray  # (n_ctrl, n_ctrl) 2 (B^T B + mu P)
    eq_rows: np.ndarray  # (m_e, n_ctrl) normalised
    eq_scale: np.ndarray  # (m_e,) original row norms (rhs is divided by these)
    eq_kind: list  # (group, index) per equality row
    null: np.ndarray  # (n_ctrl, n_free) Z
    particular: np.ndarray  # (n_ctrl, m_e) E^+
    hess_y: np.ndarray  # (n_free, n_free) Z^T H Z
    ineq_rows: np.ndarray  # (n + K, n_ctrl): ranges then accelerations (raw)
    g_rows: np.ndarray  # (m_kept, n_free) normalised rows of ineq_rows @ Z
    g_scale: np.ndarray  # (m_kept,) norms of the kept rows
    kept: np.ndarray  # (n + K,) bool: row not fixed by the equalities
    knot_in_segment: np.ndarray  # (K, n-1) bool: knot j lies in [t_i, t_i+1]

    @property
    def n_targets(self) -> int:
        return len(self.times_s)

    @property
    def n_ctrl(self) -> int:
        return self.b_targets.shape[1]


def structure_key(targets: Targets, config: SynthesisConfig) -> tuple:
    return (
        targets.times_s.tobytes(),
        targets.start_s,
        targets.end_s,
        config.knots_per_gap,
        config.boundary,
        config.zero_accel,
        config.mu,
    )


def _normalise(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norm = np.linalg.norm(rows, axis=1)
    return rows / np.where(norm > 0, norm, 1.0)[:, None], norm


def boundary_rows(knots: np.ndarray, d2_k: np.ndarray) -> np.ndarray:
    """Rows of Table 1 for a clamped cubic: S, S, S', S', S'', S'' at start, end (6, n_ctrl).
    S(ends) are the end control points and S'(start) = 3 (c1 - c0) / (k1 - k0). Leading
    dimensions (several timings) are kept: knots (..., K), d2_k (..., K, n_ctrl)."""
    n_ctrl = d2_k.shape[-1]
    ends = np.zeros((*knots.shape[:-1], 4, n_ctrl))
    ends[..., 0, 0] = ends[..., 1, -1] = 1.0
    w0 = 3.0 / (knots[..., 1] - knots[..., 0])
    w1 = 3.0 / (knots[..., -1] - knots[..., -2])
    ends[..., 2, 0], ends[..., 2, 1] = -w0, w0
    ends[..., 3, -2], ends[..., 3, -1] = -w1, w1
    return np.concatenate((ends, d2_k[..., [0, -1], :]), axis=-2)


def split_equalities(e_rows: np.ndarray):
    """Null-space basis Z (n, n - r), pseudo-inverse E^+ (n, m) and rank r of E (SVD)."""
    u, s, vt = np.linalg.svd(e_rows)
    rank = int(np.sum(s > 1e-10 * s[0]))
    return vt[rank:].T, vt[:rank].T @ np.diag(1.0 / s[:rank]) @ u[:, :rank].T, rank


def timing(targets: Targets, knots_per_gap: int):
    """(knots, knot vector, S(t_i) rows, S''(knot) rows, knot index of each t_i, h³∫S''² Gram,
    B^T B, knot-in-segment mask) of a timing, cached."""
    return _timing(
        np.ascontiguousarray(targets.times_s, float).tobytes(),
        float(targets.start_s),
        float(targets.end_s),
        int(knots_per_gap),
    )


@lru_cache(maxsize=256)
def _timing(times_bytes: bytes, start_s: float, end_s: float, knots_per_gap: int):
    """Knots and basis matrices of one timing, shared by structures that differ only in the
    equality constraints or mu (arrays are read-only)."""
    t = np.frombuffer(times_bytes)
    knots = bspline.place_knots(t, start_s, end_s, knots_per_gap)
    kv = bspline.clamped_knot_vector(knots)
    b_t = bspline.basis(kv, t)  # S(t_i)
    d2_k = bspline.basis(kv, knots, 2)  # S''(knot_j)
    at_knot = np.searchsorted(knots, t)  # every target instant is a knot (exactly)
    # mu is dimensionless: time in the smoothness term is measured in mean breakpoint gaps h,
    # mu ∫(h² S'')² dt/h = mu h³ ∫S''² dt, so the term stays small at any speaking rate.
    h = (knots[-1] - knots[0]) * (knots_per_gap + 1) / (len(knots) - 1)
    gram = h**3 * bspline.accel_gram(knots, d2_k)
    btb = b_t.T @ b_t
    tol = 1e-12 * (knots[-1] - knots[0])
    seg = (knots[:, None] >= t[None, :-1] - tol) & (knots[:, None] <= t[None, 1:] + tol)
    out = (knots, kv, b_t, d2_k, at_knot, gram, btb, seg)
    for arr in out:
        arr.flags.writeable = False
    return out


def build_structure(targets: Targets, config: SynthesisConfig) -> Structure:
    """Build the timing-dependent matrices (see module docstring)."""
    t = targets.times_s
    knots, kv, b_t, d2_k, at_knot, gram, btb, seg = timing(targets, config.knots_per_gap)
    n, n_ctrl = len(t), kv.size - 4
    hess = 2.0 * (btb + config.mu * gram)

    eq, kind = [], []
    if config.boundary:
        eq.append(boundary_rows(knots, d2_k))
        kind += [("boundary", f"{side}:{d}") for d in range(3) for side in ("start", "end")]
    if config.zero_accel:
        eq.append(d2_k[at_knot])
        kind += [("zero_accel", i) for i in range(n)]
    if eq:
        e_rows, e_scale = _normalise(np.vstack(eq))
        null, particular, _ = split_equalities(e_rows)
    else:
        e_rows, e_scale = np.zeros((0, n_ctrl)), np.zeros(0)
        null, particular = np.eye(n_ctrl), np.zeros((n_ctrl, 0))
    if null.shape[1] == 0:
        raise InputError(
            "synthesis: the equality constraints leave no freedom; use more "
            "knots_per_gap or switch off zero acceleration at targets"
        )
    hess_y = null.T @ hess @ null
    try:
        np.linalg.cholesky(hess_y)
    except np.linalg.LinAlgError:
        raise InputError(
            "synthesis: the problem is underdetermined (too few targets for the "
            "constraints switched on); switch on the boundary constraints or "
            "give at least two targets"
        ) from None
    ineq = np.vstack((b_t, d2_k))
    g = ineq @ null
    g_norm = np.linalg.norm(g, axis=1)
    raw_norm = np.linalg.norm(ineq, axis=1)
    kept = g_norm > ZERO_ROW * raw_norm
    g_rows = g[kept] / g_norm[kept, None]

    return Structure(
        key=structure_key(targets, config),
        times_s=t,
        knots=knots,
        knot_vector=kv,
        mu=config.mu,
        boundary=config.boundary,
        zero_accel=config.zero_accel,
        b_targets=b_t,
        d2_knots=d2_k,
        gram=gram,
        hessian=hess,
        eq_rows=e_rows,
        eq_scale=e_scale,
        eq_kind=kind,
        null=null,
        particular=particular,
        hess_y=hess_y,
        ineq_rows=ineq,
        g_rows=g_rows,
        g_scale=g_norm[kept],
        kept=kept,
        knot_in_segment=seg,
    )


@dataclass
class Columns:
    """Value data of m single-PC problems sharing one :class:`Structure`.

    goal, lower, upper : (n, m); accel_bound : (K, m) (inf = free); eq_rhs : (m_e, m) already
    divided by ``Structure.eq_scale``; gamma : (m,) (NaN when the global limit is off);
    boundary_values : (2, m) start and end values; origin : list of (problem, pc) per column.
    """

    goal: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    accel_bound: np.ndarray
    eq_rhs: np.ndarray
    gamma: np.ndarray
    boundary_values: np.ndarray
    origin: list

    @property
    def m(self) -> int:
        return self.goal.shape[1]

    def select(self, cols) -> Columns:
        cols = np.atleast_1d(cols)
        return Columns(
            self.goal[:, cols],
            self.lower[:, cols],
            self.upper[:, cols],
            self.accel_bound[:, cols],
            self.eq_rhs[:, cols],
            self.gamma[cols],
            self.boundary_values[:, cols],
            [self.origin[c] for c in cols],
        )


def _per_pc(name: str, value, n_pcs: int, default: np.ndarray) -> np.ndarray:
    if value is None:
        return default
    if np.ndim(value) == 0:
        return np.full(n_pcs, float(value))
    arr = np.broadcast_to(np.asarray(value, float), (n_pcs,)) if np.ndim(value) <= 1 else None
    if arr is None or arr.shape != (n_pcs,):
        raise InputError(f"{name} must be a number or one per PC ({n_pcs}), got {value!r}")
    return np.array(arr)


def local_bound_per_knot(structure: Structure, accel_bounds: np.ndarray | None) -> np.ndarray:
    """Eq. 2.5 per knot: the smallest lambda of the segments holding the knot, (K, n_pcs)."""
    k = len(structure.knots)
    if accel_bounds is None:
        return np.full((k, 1), np.inf)
    lam = np.where(structure.knot_in_segment[:, :, None], accel_bounds[None, :, :], np.inf)
    return lam.min(axis=1) if lam.shape[1] else np.full((k, accel_bounds.shape[1]), np.inf)


def build_columns(
    structure: Structure,
    targets: Targets,
    config: SynthesisConfig,
    gamma: np.ndarray,
    problem_index: int = 0,
) -> Columns:
    """Columns for every PC of one problem; ``gamma`` (n_pcs,) is numeric (NaN = off)."""
    p = targets.n_pcs
    n, k = targets.n_targets, len(structure.knots)
    if config.ranges:
        lower, upper = targets.lower, targets.upper
    else:
        lower, upper = np.full((n, p), -np.inf), np.full((n, p), np.inf)
    bound = np.full((k, p), np.inf)
    if config.global_accel:
        bound = np.minimum(bound, np.where(np.isnan(gamma), np.inf, gamma)[None, :])
    if config.local_accel and targets.accel_bounds is not None:
        bound = np.minimum(bound, local_bound_per_knot(structure, targets.accel_bounds))
    start = _per_pc("start_value", config.start_value, p, targets.centre[0])
    end = _per_pc("end_value", config.end_value, p, targets.centre[-1])
    rhs = np.zeros((len(structure.eq_kind), p))
    if structure.boundary:  # rows 0 and 1 are S(start) and S(end) (see build_structure)
        rhs[0] = start / structure.eq_scale[0]
        rhs[1] = end / structure.eq_scale[1]
    return Columns(
        goal=targets.goal,
        lower=lower,
        upper=upper,
        accel_bound=bound,
        eq_rhs=rhs,
        gamma=np.where(config.global_accel, gamma, np.nan).astype(float),
        boundary_values=np.vstack((start, end)),
        origin=[(problem_index, j) for j in range(p)],
    )


def concat_columns(blocks: list[Columns]) -> Columns:
    return Columns(
        *(
            np.concatenate([getattr(b, f) for b in blocks], axis=-1)
            for f in ("goal", "lower", "upper", "accel_bound", "eq_rhs", "gamma", "boundary_values")
        ),
        origin=[o for b in blocks for o in b.origin],
    )


@dataclass
class ReducedData:
    """Per-column data of the reduced QP in y: f (n_free, m), bounds (m_kept, m), x0 (n_ctrl, m)."""

    x0: np.ndarray
    f: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    fixed_violation: np.ndarray  # (m,) worst violation of rows fixed by the equalities


def row_bounds(structure: Structure, cols: Columns) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the raw inequality rows (ranges then knot accelerations), (n + K, m)."""
    return (np.vstack((cols.lower, -cols.accel_bound)), np.vstack((cols.upper, cols.accel_bound)))


def reduce(structure: Structure, cols: Columns) -> ReducedData:
    x0 = structure.particular @ cols.eq_rhs
    grad0 = structure.hessian @ x0 - 2.0 * structure.b_targets.T @ cols.goal
    f = structure.null.T @ grad0
    lo, hi = row_bounds(structure, cols)
    ax0 = structure.ineq_rows @ x0
    scale = structure.g_scale[:, None]
    kept = structure.kept
    lower = (lo[kept] - ax0[kept]) / scale
    upper = (hi[kept] - ax0[kept]) / scale
    fixed = ~kept
    if fixed.any():
        over = np.maximum(ax0[fixed] - hi[fixed], lo[fixed] - ax0[fixed])
        fixed_violation = np.max(over, axis=0)
    else:
        fixed_violation = np.full(cols.m, -np.inf)
    return ReducedData(x0, f, lower, upper, fixed_violation)


def objective_parts(structure: Structure, x: np.ndarray, goal: np.ndarray):
    """(fit, smoothness) per column: sum (S(t_i)-g_i)^2 and mu h³∫S''²; x (n_ctrl, m)."""
    fit = np.sum((structure.b_targets @ x - goal) ** 2, axis=0)
    smooth = structure.mu * np.einsum("im,ij,jm->m", x, structure.gram, x)
    return fit, smooth


def violations(structure: Structure, x: np.ndarray, cols: Columns) -> np.ndarray:
    """Largest violation per column at the rows: equalities (normalised), ranges (value
    units) and knot accelerations (relative to their bound, or absolute if the bound < 1)."""
    eq = np.abs(structure.eq_rows @ x - cols.eq_rhs).max(axis=0, initial=0.0)
    s = structure.b_targets @ x
    rng = np.maximum(s - cols.upper, cols.lower - s).max(axis=0, initial=-np.inf)
    acc = np.abs(structure.d2_knots @ x)
    bound = cols.accel_bound
    rel = (acc - bound) / np.maximum(np.where(np.isfinite(bound), bound, 1.0), 1.0)
    return np.maximum.reduce([eq, np.maximum(rng, 0), np.maximum(rel.max(axis=0), 0)])

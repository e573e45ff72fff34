"""Adapter over the synthesis engine for the evaluation: every Table 4 experiment and PC of one
take solved on one shared set of timing matrices, and sampled with one basis matrix.

The synthesis engine treats each PC of a :class:`~toolkit.synthesis.model.Targets` as an
independent column of one QP structure (same instants, knots and equality constraints). The
evaluation uses that: the 12 constraint experiments x the evaluated PCs of a take are the
columns of *one* ``Targets`` (experiments without local limits get ``inf`` bounds, which leave
their segments free, exactly as with local limits off), so the matrices are built once per take
and daqp solves column after column in one workspace. The 4 spline experiments are likewise one
call of the spline baseline.

Why not ``synthesize_batch``: it diagnoses every infeasible problem (a deletion filter of linear
programs, tens of ms each), which the evaluation does not need; here an infeasible column is only
*classified* (does the conflict involve gamma or not?) with one extra QP solve. The matrices,
constraints and solver are the synthesis engine's own (:mod:`toolkit.synthesis.problem`,
:func:`toolkit.synthesis.solve.solve_columns_daqp`, :func:`toolkit.synthesis.gamma.auto_gamma`,
:mod:`toolkit.synthesis.baseline`), so a curve is the one ``synthesize`` returns for the same
targets and settings (checked in the tests).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from visemecap.errors import InputError
from visemecap.toolkit.synthesis import bspline
from visemecap.toolkit.synthesis.baseline import spline_baseline_batch
from visemecap.toolkit.synthesis.column_qp import solve_columns_daqp
from visemecap.toolkit.synthesis.gamma import auto_gamma
from visemecap.toolkit.synthesis.model import SynthesisConfig, Targets
from visemecap.toolkit.synthesis.problem import (
    ZERO_ROW,
    Structure,
    build_columns,
    build_structure,
    split_equalities,
)

#: Column status: solved at the requested gamma / solved after raising gamma to the smallest
#: feasible one / infeasible even without the global limit / solver failure.
OK, RAISED, INFEASIBLE, FAILED = "ok", "gamma-raised", "infeasible", "failed"


@dataclass
class TakeCurves:
    """Sampled synthetic curves of one take: ``values`` (n_samples, m) one column per problem
    (spline columns first), ``status`` (m,) and ``gamma`` (m,) (NaN for spline columns)."""

    values: np.ndarray
    status: list
    gamma: np.ndarray


def _column(targets: Targets, config: SynthesisConfig, j: int) -> tuple[Targets, SynthesisConfig]:
    """Column ``j`` of a multi-column problem as a problem of its own."""

    def pick(v):
        return v if v is None or np.ndim(v) == 0 else np.asarray(v, float)[j]

    return targets.pc(j), config.with_(
        start_value=pick(config.start_value),
        end_value=pick(config.end_value),
        gamma=pick(config.gamma) if not isinstance(config.gamma, str) else config.gamma,
    )


def zero_velocity_structure(targets: Targets, config: SynthesisConfig) -> Structure:
    """The QP structure of ``config`` (whose ``zero_accel`` is off) with S'(t_i) = 0 at every
    target as further equality rows: the zero-velocity variant of Eq. 2.7.

    The synthesis engine's equality rows are Table 1's and Eq. 2.7's; this adds first-derivative
    rows at the target instants (right-hand side 0, so ``build_columns`` needs nothing more) and
    eliminates the enlarged set the engine's way (normalised rows, SVD null space, inequality
    rows projected on it). Rows made redundant (with ``span="utterance"`` the first and last
    targets are the domain's ends, where Table 1 already asks S' = 0) drop out in the rank."""
    if config.zero_accel:
        raise ValueError("zero velocity replaces Eq. 2.7: build it with zero_accel off")
    base = build_structure(targets, config)
    d1 = bspline.basis(base.knot_vector, targets.times_s, 1)  # (n, n_ctrl) S'(t_i)
    rows = np.vstack((base.eq_rows * base.eq_scale[:, None], d1))
    scale = np.linalg.norm(rows, axis=1)
    rows = rows / np.where(scale > 0, scale, 1.0)[:, None]
    null, particular, _rank = split_equalities(rows)
    if null.shape[1] == 0:
        raise InputError(
            "synthesis: zero velocity at every target leaves no freedom; use more knots_per_gap"
        )
    g = base.ineq_rows @ null
    g_norm = np.linalg.norm(g, axis=1)
    kept = g_norm > ZERO_ROW * np.linalg.norm(base.ineq_rows, axis=1)
    return replace(
        base,
        key=base.key + ("zero-velocity",),
        eq_rows=rows,
        eq_scale=scale,
        eq_kind=base.eq_kind + [("zero_velocity", i) for i in range(len(targets.times_s))],
        null=null,
        particular=particular,
        hess_y=null.T @ base.hessian @ null,
        g_rows=g[kept] / g_norm[kept, None],
        g_scale=g_norm[kept],
        kept=kept,
    )


def solve_take(
    spline: Targets | None,
    spline_config: SynthesisConfig | None,
    constrained: Targets | None,
    config: SynthesisConfig | None,
    gamma: np.ndarray | None,
    sample_times: np.ndarray,
    zero_velocity: bool = False,
) -> TakeCurves:
    """Synthesise the columns of one take's problems and sample them.

    Parameters
    ----------
    spline, spline_config : columns interpolated by the spline baseline (or None).
    constrained, config : columns of the QP (or None); ``config.start_value`` /
        ``end_value`` may be (m,) arrays.
    gamma : (m,) requested global limit per constrained column; NaN = "auto" (smallest
        feasible, by bisection). A column infeasible at its gamma but feasible without the
        global limit is re-solved at the smallest feasible gamma (status ``gamma-raised``).
    sample_times : (n_samples,) s.
    zero_velocity : S'(t_i) = 0 at every target of the constrained columns
        (:func:`zero_velocity_structure`; ``config.zero_accel`` must be off).

    Returns
    -------
    TakeCurves; infeasible or failed columns are NaN.
    """
    cols_x, status, gammas = [], [], []
    kv = None
    if spline is not None:
        result = spline_baseline_batch([spline], spline_config)[0]
        kv = result.knots
        cols_x.append(result.control_points)
        status += [OK] * spline.n_pcs
        gammas.append(np.full(spline.n_pcs, np.nan))
    if constrained is not None:
        if zero_velocity:
            structure = zero_velocity_structure(constrained, config)
        else:
            structure = build_structure(constrained, config)
        if kv is not None and not np.array_equal(kv, structure.knot_vector):
            raise AssertionError("spline and constraint problems of one take use different knots")
        kv = structure.knot_vector
        g = np.asarray(gamma, float).copy()
        auto = np.isnan(g)
        if auto.any():
            g[auto] = auto_gamma(structure, constrained, config)[auto]
        sol = solve_columns_daqp(structure, build_columns(structure, constrained, config, g))
        x = sol.x.copy()
        st = [
            OK if s == "optimal" else (INFEASIBLE if s == "infeasible" else FAILED)
            for s in sol.status
        ]
        for j in [j for j, s in enumerate(st) if s == INFEASIBLE and not auto[j]]:
            tj, cj = _column(constrained, config, j)
            free = cj.with_(global_accel=False, gamma=None)
            fcols = build_columns(structure, tj, free, np.array([np.nan]))
            if solve_columns_daqp(structure, fcols).status[0] != "optimal":
                continue  # conflict without gamma: ranges / local limits / zero acceleration
            gj = max(float(auto_gamma(structure, tj, cj)[0]), g[j])
            retry = solve_columns_daqp(structure, build_columns(structure, tj, cj, np.array([gj])))
            if retry.status[0] == "optimal":
                x[:, j] = retry.x[:, 0]
                st[j], g[j] = RAISED, gj
        x[:, [j for j, s in enumerate(st) if s not in (OK, RAISED)]] = np.nan
        cols_x.append(x)
        status += st
        gammas.append(g)
    values = bspline.basis(kv, sample_times) @ np.hstack(cols_x)
    return TakeCurves(values, status, np.concatenate(gammas))

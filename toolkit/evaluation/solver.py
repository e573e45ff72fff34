"""Adapter over the synthesis engine for the evaluation: every Table 4 experiment and PC of a
take solved as columns of one set of timing matrices, and sampled.

The synthesis engine treats each PC of a :class:`~toolkit.synthesis.model.Targets` as an
independent column of one QP structure (same instants, knots and equality constraints). The
evaluation uses that: the 12 constraint experiments x the evaluated PCs of a take are the
columns of *one* ``Targets`` (experiments without local limits get ``inf`` bounds, which leave
their segments free, exactly as with local limits off). The 4 spline experiments are likewise
the columns of one spline baseline problem.

:func:`solve_takes` (what :func:`toolkit.evaluation.experiments.evaluate_job` uses) solves the
takes of a whole job at once: the QPs of all takes with the same timing pattern go through the
stacked solver of :mod:`toolkit.synthesis.stacked` (matrices built as stacks, batched certified
active-set steps, daqp for the rest) and the spline baselines through
:func:`toolkit.synthesis.baseline.spline_control_points_stacked`. :func:`solve_take` is the
take-by-take path (one structure per take, :func:`toolkit.synthesis.column_qp.solve_columns_daqp`):
it serves what the stacks do not take (gamma "auto", zero velocity) and is kept as the previous
implementation that the tests and ``benchmarks/evaluate.py`` compare with.

Why not ``synthesize_batch``: it diagnoses every infeasible problem (a deletion filter of linear
programs, tens of ms each), which the evaluation does not need; here an infeasible column is only
*classified* (does the conflict involve gamma or not?) with one extra QP solve. The matrices,
constraints and solvers are the synthesis engine's own (:mod:`toolkit.synthesis.problem`,
:mod:`toolkit.synthesis.stacked`, :func:`toolkit.synthesis.gamma.auto_gamma`,
:mod:`toolkit.synthesis.baseline`), so a curve is the one ``synthesize`` returns for the same
targets and settings (checked in the tests).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from visemecap.errors import InputError, VisemecapError
from visemecap.toolkit.synthesis import bspline
from visemecap.toolkit.synthesis.baseline import (
    spline_baseline_batch,
    spline_control_points_stacked,
)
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
from visemecap.toolkit.synthesis.stacked import build_stacked, pattern_key, solve_stacked_columns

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


def _raise_gamma(
    structure: Structure,
    constrained: Targets,
    config: SynthesisConfig,
    g: np.ndarray,
    auto: np.ndarray,
    x: np.ndarray,
    st: list,
) -> None:
    """Re-solve at the smallest feasible gamma every column infeasible at its requested one
    but feasible without the global limit: ``x`` (n_ctrl, m), ``st`` and ``g`` updated."""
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
        _raise_gamma(structure, constrained, config, g, auto, x, st)
        x[:, [j for j, s in enumerate(st) if s not in (OK, RAISED)]] = np.nan
        cols_x.append(x)
        status += st
        gammas.append(g)
    values = bspline.basis(kv, sample_times) @ np.hstack(cols_x)
    return TakeCurves(values, status, np.concatenate(gammas))


@dataclass
class TakeProblem:
    """The arguments of :func:`solve_take` for one take."""

    spline: Targets | None
    spline_config: SynthesisConfig | None
    constrained: Targets | None
    config: SynthesisConfig | None
    gamma: np.ndarray | None
    sample_times: np.ndarray
    zero_velocity: bool = False


def solve_take_problem(tp: TakeProblem) -> TakeCurves:
    """:func:`solve_take` of one :class:`TakeProblem`."""
    return solve_take(
        tp.spline,
        tp.spline_config,
        tp.constrained,
        tp.config,
        tp.gamma,
        tp.sample_times,
        zero_velocity=tp.zero_velocity,
    )


def solve_takes(takes: Sequence[TakeProblem]) -> list:
    """:func:`solve_take` for many takes at once: the same curves (to rounding; the tests and
    ``benchmarks/evaluate.py`` compare both), with the matrices of every take of one timing
    pattern built and solved as stacks (:mod:`toolkit.synthesis.stacked`,
    :func:`toolkit.synthesis.baseline.spline_control_points_stacked`) instead of take by take.

    Takes the stacks do not hold (a requested gamma "auto", zero velocity, a structure the
    stacked path refuses) and columns infeasible at their gamma take the per-take path.
    Returns, per take, its :class:`TakeCurves` or the :class:`VisemecapError` it raised.
    """
    out: list = [None] * len(takes)
    with_spline = [i for i, tp in enumerate(takes) if tp.spline is not None]
    try:
        solved = spline_control_points_stacked(
            [takes[i].spline for i in with_spline], [takes[i].spline_config for i in with_spline]
        )
    except VisemecapError:  # some take's error: found take by take below
        solved = [None] * len(with_spline)
    spline_x = dict(zip(with_spline, solved))
    stacked = {}
    patterns: dict[tuple, list[int]] = {}
    for i, tp in enumerate(takes):
        if tp.constrained is None or tp.zero_velocity or np.isnan(tp.gamma).any():
            continue
        patterns.setdefault(pattern_key(tp.constrained, tp.config), []).append(i)
    for members in patterns.values():
        problems = [takes[i].constrained for i in members]
        configs = [takes[i].config for i in members]
        st, held, which = build_stacked(problems, configs)
        if st is None:
            continue
        idx = [i for i, h in zip(members, held.tolist()) if h]
        gammas = [
            np.asarray(takes[i].gamma, float)
            if takes[i].config.global_accel
            else np.full(takes[i].constrained.n_pcs, np.nan)
            for i in idx
        ]
        which = which[held]
        sol = solve_stacked_columns(
            [takes[i].constrained for i in idx],
            [takes[i].config for i in idx],
            gammas,
            st,
            which,
        )
        for b, i in enumerate(idx):
            stacked[i] = (st.knot_vector[which[b]], sol, b)
    for i, tp in enumerate(takes):
        try:
            if (tp.spline is not None and spline_x.get(i) is None) or (
                tp.constrained is not None and i not in stacked
            ):
                out[i] = solve_take_problem(tp)
            else:
                out[i] = _stacked_take(tp, spline_x.get(i), stacked.get(i))
        except VisemecapError as exc:
            out[i] = exc
    return out


def _stacked_take(tp: TakeProblem, spline, constrained) -> TakeCurves:
    """The curves of one take from its stacked solutions (see :func:`solve_takes`)."""
    cols_x, status, gammas = [], [], []
    kv = None
    if spline is not None:
        kv, x = spline
        cols_x.append(x)
        status += [OK] * tp.spline.n_pcs
        gammas.append(np.full(tp.spline.n_pcs, np.nan))
    if constrained is not None:
        kv_c, sol, b = constrained
        if kv is not None and not np.array_equal(kv, kv_c):
            raise AssertionError("spline and constraint problems of one take use different knots")
        kv = kv_c
        lo, hi = sol.first[b], sol.first[b + 1]
        x = sol.x[lo:hi].T.copy()
        st = [
            INFEASIBLE if bad else (OK if s == "optimal" else FAILED)
            for bad, s in zip(sol.infeasible[lo:hi], sol.status[lo:hi])
        ]
        g = np.asarray(tp.gamma, float).copy()
        if INFEASIBLE in st:
            structure = build_structure(tp.constrained, tp.config)
            _raise_gamma(structure, tp.constrained, tp.config, g, np.isnan(g), x, st)
        x[:, [j for j, s in enumerate(st) if s not in (OK, RAISED)]] = np.nan
        cols_x.append(x)
        status += st
        gammas.append(g)
    # SciPy's de Boor evaluation: the same values as basis @ x (to rounding) without the
    # dense basis of every sample
    values = bspline.evaluate(kv, np.hstack(cols_x), tp.sample_times)
    return TakeCurves(values, status, np.concatenate(gammas))

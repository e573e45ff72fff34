"""Solving the synthesis QP: the exact dense path (daqp), the batch API and the public entry points.

``synthesize(targets, config)`` solves every PC of one utterance; ``synthesize_batch`` solves many
utterances, building the timing-dependent matrices once per distinct timing (see
:mod:`toolkit.synthesis.problem`) and reusing one daqp workspace for all PCs and takes with that
timing. The references of :mod:`toolkit.synthesis.reference` (SciPy SLSQP, the paper's iteration
Eq. 2.8–2.10) are selected with ``solver="slsqp"`` / ``solver="paper"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import daqp
import numpy as np

from visemecap.errors import InputError, VisemecapError

from .model import SynthesisConfig, SynthesisResult, Targets
from .problem import (
    Columns,
    Structure,
    build_columns,
    build_structure,
    concat_columns,
    objective_parts,
    reduce,
    structure_key,
)

SOLVERS = ("daqp", "slsqp", "paper", "clarabel")
#: daqp settings: tight primal tolerance on the unit-norm rows, no proximal regularisation
#: (the reduced Hessian is positive definite thanks to mu∫S''²).
DAQP_SETTINGS = {"primal_tol": 1e-11, "eps_prox": 0.0, "iter_limit": 2000}
FEASIBILITY_TOL = 1e-9


class SolverError(VisemecapError):
    """The solver failed on a problem that is not known to be infeasible (a bug or numerics)."""


@dataclass
class ColumnSolution:
    x: np.ndarray  # (n_ctrl, m) control points
    status: list  # per column: "optimal" | "infeasible" | "failed: ..."
    iterations: np.ndarray  # (m,)


def _workspace(structure: Structure, f0, lo0, up0):
    if structure._model is None:
        model = daqp.Model()
        model.settings = DAQP_SETTINGS
        flag, _ = model.setup(structure.hess_y, f0, structure.g_rows, up0, lo0)
        if flag < 0:
            raise SolverError(
                f"daqp setup failed (flag {flag}); the reduced Hessian is not positive definite"
            )
        structure._model = model
    return structure._model


def solve_reduced_daqp(
    structure: Structure, f: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> tuple[np.ndarray, list, np.ndarray]:
    """Solve the reduced QPs column by column: y (n_free, m), flags, iterations."""
    m = f.shape[1]
    f_t, lo_t, up_t = (np.ascontiguousarray(a.T) for a in (f, lower, upper))
    y = np.empty((structure.null.shape[1], m))
    flags, iters = [], np.zeros(m, int)
    if structure.g_rows.shape[0] == 0:  # no inequality rows: y = -H^-1 f
        y[:] = -np.linalg.solve(structure.hess_y, f)
        return y, [1] * m, iters
    model = _workspace(structure, f_t[0], lo_t[0], up_t[0])
    cold = np.zeros(structure.g_rows.shape[0], dtype=np.int32)
    for j in range(m):
        model.update(f=f_t[j], bupper=up_t[j], blower=lo_t[j], sense=cold)
        yj, _, flag, info = model.solve()
        if flag < 0 and flag != -1:  # not a proof of infeasibility: retry once from scratch
            yj, _, flag, info = daqp.solve(
                structure.hess_y, f_t[j], structure.g_rows, up_t[j], lo_t[j], **DAQP_SETTINGS
            )
        y[:, j] = yj
        flags.append(flag)
        iters[j] = info["iterations"]
    return y, flags, iters


def solve_columns_daqp(structure: Structure, cols: Columns) -> ColumnSolution:
    red = reduce(structure, cols)
    y, flags, iters = solve_reduced_daqp(structure, red.f, red.lower, red.upper)
    x = red.x0 + structure.null @ y
    status = []
    for j, flag in enumerate(flags):
        if red.fixed_violation[j] > FEASIBILITY_TOL or flag == -1:
            status.append("infeasible")
        elif flag >= 1:
            status.append("optimal")
        else:
            status.append(f"failed: daqp exit flag {flag}")
    return ColumnSolution(x, status, iters)


def solve_columns(structure: Structure, cols: Columns, solver: str = "daqp") -> ColumnSolution:
    if solver == "daqp":
        return solve_columns_daqp(structure, cols)
    from . import reference

    if solver == "slsqp":
        return reference.solve_columns_slsqp(structure, cols)
    if solver == "paper":
        return reference.solve_columns_paper(structure, cols)
    if solver == "clarabel":
        return reference.solve_columns_clarabel(structure, cols)
    raise InputError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")


def _numeric_gamma(targets: Targets, config: SynthesisConfig) -> np.ndarray | None:
    """gamma per PC, NaN when off; None when it must be found ('auto')."""
    p = targets.n_pcs
    if not config.global_accel:
        return np.full(p, np.nan)
    if isinstance(config.gamma, str):
        return None
    g = np.asarray(config.gamma, float)
    if g.ndim == 0:
        return np.full(p, float(g))
    if g.shape != (p,):
        raise InputError(f"gamma must be a number or one per PC ({p}), got shape {g.shape}")
    return g


def _problem_columns(
    structure: Structure, targets: Targets, config: SynthesisConfig, index: int
) -> Columns:
    gamma = _numeric_gamma(targets, config)
    if gamma is None:
        from .gamma import auto_gamma

        gamma = auto_gamma(structure, targets, config)
    return build_columns(structure, targets, config, gamma, index)


def _result(
    structure: Structure,
    targets: Targets,
    config: SynthesisConfig,
    solver: str,
    cols: Columns,
    sol: ColumnSolution,
) -> SynthesisResult:
    fit, smooth = objective_parts(structure, sol.x, cols.goal)
    status = (
        "optimal"
        if all(s == "optimal" for s in sol.status)
        else next(s for s in sol.status if s != "optimal")
    )
    return SynthesisResult(
        knots=structure.knot_vector.copy(),
        degree=3,
        control_points=sol.x,
        status=status,
        pc_status=tuple(sol.status),
        objective=fit + smooth,
        fit=fit,
        smoothness=smooth,
        gamma=cols.gamma.copy(),
        mu=config.mu,
        constraints=config.constraints,
        solver=solver,
        targets=targets,
        config=config,
        start_value=cols.boundary_values[0].copy(),
        end_value=cols.boundary_values[1].copy(),
        iterations=sol.iterations,
    )


def synthesize_batch(
    problems: Sequence[Targets],
    config: SynthesisConfig = SynthesisConfig(),
    solver: str = "daqp",
    errors: str = "raise",
    configs: Sequence[SynthesisConfig] | None = None,
) -> list:
    """Solve many utterances; the matrices are built once per distinct timing.

    Parameters
    ----------
    problems : targets of each utterance (any number of PCs each).
    config : shared configuration, or ``configs`` one per problem.
    solver : "daqp" (exact, default), "slsqp", "paper" (references) or "clarabel"
        (independent interior-point check; a development dependency).
    errors : "raise" raises the first :class:`InfeasibleError` (with its diagnosis); "collect"
        puts the exception in that problem's slot and carries on.

    Returns
    -------
    list of :class:`SynthesisResult` (or exceptions with ``errors="collect"``), in input order.
    """
    from .infeasible import diagnose

    if errors not in ("raise", "collect"):
        raise InputError("errors must be 'raise' or 'collect'")
    configs = list(configs) if configs is not None else [config] * len(problems)
    if len(configs) != len(problems):
        raise InputError(f"{len(configs)} configs for {len(problems)} problems")
    groups: dict[tuple, list[int]] = {}
    for i, (t, c) in enumerate(zip(problems, configs)):
        groups.setdefault(structure_key(t, c), []).append(i)
    out: list = [None] * len(problems)
    for members in groups.values():
        structure = build_structure(problems[members[0]], configs[members[0]])
        blocks = []
        for i in members:
            try:
                blocks.append(_problem_columns(structure, problems[i], configs[i], i))
            except VisemecapError as exc:
                if errors == "raise":
                    raise
                out[i] = exc
        if not blocks:
            continue
        cols = concat_columns(blocks)
        sol = solve_columns(structure, cols, solver)
        start = 0
        for block in blocks:
            i = block.origin[0][0]
            sl = slice(start, start + block.m)
            start += block.m
            part = ColumnSolution(sol.x[:, sl], sol.status[sl], sol.iterations[sl])
            bad = [j for j, s in enumerate(part.status) if s == "infeasible"]
            if bad and solver == "daqp":
                exc = diagnose(structure, block.select(bad[0]), problems[i], configs[i], pc=bad[0])
                if errors == "raise":
                    raise exc
                out[i] = exc
                continue
            out[i] = _result(structure, problems[i], configs[i], solver, block, part)
    return out


def synthesize(
    targets: Targets, config: SynthesisConfig = SynthesisConfig(), solver: str = "daqp"
) -> SynthesisResult:
    """Synthesise the trajectory of one utterance (every PC of ``targets``).

    Raises
    ------
    InfeasibleError
        (:class:`toolkit.synthesis.infeasible.SynthesisInfeasibleError`) naming the conflicting
        constraint groups and target indices.
    """
    return synthesize_batch([targets], config, solver)[0]

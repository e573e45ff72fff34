"""Solving the synthesis QP: the exact dense path (daqp), the batch API and the public entry points.

``synthesize(targets, config)`` solves every PC of one utterance; ``synthesize_batch`` solves many
utterances, building the timing-dependent matrices once per distinct timing (see
:mod:`toolkit.synthesis.problem`) and solving all PCs and takes with that timing as columns of one
column QP (:mod:`toolkit.synthesis.column_qp`, which owns the daqp workspace). The references of
:mod:`toolkit.synthesis.reference` (SciPy SLSQP, the paper's iteration Eq. 2.8–2.10) are selected
with ``solver="slsqp"`` / ``solver="paper"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from threadpoolctl import ThreadpoolController

from visemecap.errors import InputError, VisemecapError

from . import reference
from .column_qp import ColumnSolution, solve_columns_daqp
from .gamma import auto_gamma
from .infeasible import DeferredInfeasibleError, diagnose
from .model import SynthesisConfig, SynthesisResult, Targets
from .problem import (
    Columns,
    Structure,
    build_columns,
    build_structure,
    concat_columns,
    objective_parts,
    structure_key,
)
from .stacked import build_stacked, pattern_key, solve_stacked_problems

SOLVERS = ("daqp", "daqp-loop", "slsqp", "paper", "clarabel")


def solve_columns(structure: Structure, cols: Columns, solver: str = "daqp") -> ColumnSolution:
    if solver == "daqp":
        return solve_columns_daqp(structure, cols)
    if solver == "daqp-loop":
        return solve_columns_daqp(structure, cols, batched=False)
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


@lru_cache(maxsize=1)
def _blas_controller() -> ThreadpoolController:
    """The BLAS libraries loaded by the time of the first solve (NumPy's and SciPy's)."""
    return ThreadpoolController()


def one_blas_thread():
    """Context manager: BLAS limited to one thread inside (the libraries are looked up once per
    process; ``threadpool_limits`` looks them up on every call, ~6 ms)."""
    return _blas_controller().limit(limits=1, user_api="blas")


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
    solver : "daqp" (exact, default: problems of one pattern stacked, certified active-set
        steps, daqp for the rest), "daqp-loop" (the same optimum, one timing at a time and
        every column by daqp), "slsqp", "paper" (references) or "clarabel" (independent
        interior-point check; a development dependency).
    errors : "raise" raises the first :class:`InfeasibleError` (with its diagnosis); "collect"
        puts the exception in that problem's slot and carries on.

    Returns
    -------
    list of :class:`SynthesisResult` (or exceptions with ``errors="collect"``), in input order.
    """
    if errors not in ("raise", "collect"):
        raise InputError("errors must be 'raise' or 'collect'")
    configs = list(configs) if configs is not None else [config] * len(problems)
    if len(configs) != len(problems):
        raise InputError(f"{len(configs)} configs for {len(problems)} problems")
    # Every matrix here is tens of rows: a threaded BLAS gains nothing on them and, on a busy
    # machine, its threads wait for cores (the whole batch ran 1.6x slower at load 8).
    with one_blas_thread():
        return _synthesize_groups(problems, configs, solver, errors)


def _stackable(targets: Targets, config: SynthesisConfig) -> np.ndarray | None:
    """The numeric gamma per PC of a problem the stacked path takes, or None (``gamma="auto"``,
    or a setting the per-structure path must report)."""
    p = targets.n_pcs
    for value in (config.start_value, config.end_value):
        if value is not None and type(value) not in _NUMBERS and np.shape(value) != (p,):
            return None
    if not config.global_accel:
        return _NO_GAMMA if p == 1 else np.full(p, np.nan)
    g = config.gamma
    if type(g) in _NUMBERS:
        return np.array((float(g),) * p)  # (np.full costs 4x as much, once per problem)
    if isinstance(g, str) or np.shape(g) != (p,):
        return None
    return np.asarray(g, float)


_NUMBERS = (float, int, np.float64)
_NO_GAMMA = np.full(1, np.nan)  # shared by one-PC problems without gamma: only ever read
_NO_GAMMA.flags.writeable = False


def _diagnosis(targets: Targets, config: SynthesisConfig, pc: int):
    """The diagnosis of column ``pc`` of one problem, made on the per-structure path."""
    structure = build_structure(targets, config)
    cols = _problem_columns(structure, targets, config, 0)
    return diagnose(structure, cols.select(pc), targets, config, pc=pc)


def _synthesize_groups(problems, configs, solver: str, errors: str) -> list:
    out: list = [None] * len(problems)
    rest = list(range(len(problems)))
    if solver == "daqp":
        rest = _synthesize_stacked(problems, configs, errors, out)
    groups: dict[tuple, list[int]] = {}
    for i in rest:
        groups.setdefault(structure_key(problems[i], configs[i]), []).append(i)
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
            if bad and solver in ("daqp", "daqp-loop"):
                exc = diagnose(structure, block.select(bad[0]), problems[i], configs[i], pc=bad[0])
                if errors == "raise":
                    raise exc
                out[i] = exc
                continue
            out[i] = _result(structure, problems[i], configs[i], solver, block, part)
    return out


def _synthesize_stacked(problems, configs, errors: str, out: list) -> list[int]:
    """Solve on the stacked path (:mod:`toolkit.synthesis.stacked`) every problem it takes,
    filling ``out``; returns the indices left for the per-structure path."""
    rest, patterns = [], {}
    gammas: dict[int, np.ndarray] = {}
    for i, (t, c) in enumerate(zip(problems, configs)):
        g = _stackable(t, c)
        if g is None:
            rest.append(i)
        else:
            gammas[i] = g
            patterns.setdefault(pattern_key(t, c), []).append(i)
    for members in patterns.values():
        st, held, which = build_stacked(
            [problems[i] for i in members], [configs[i] for i in members]
        )
        rest += [i for i, h in zip(members, held) if not h]
        if st is None:
            continue
        idx = [i for i, h in zip(members, held) if h]
        which = which[held]

        def infeasible(b: int, pc: int, idx=idx):
            t, c = problems[idx[b]], configs[idx[b]]
            if errors == "raise":
                raise _diagnosis(t, c, pc)
            return DeferredInfeasibleError(lambda: _diagnosis(t, c, pc))

        results = solve_stacked_problems(
            [problems[i] for i in idx],
            [configs[i] for i in idx],
            [gammas[i] for i in idx],
            st,
            which,
            infeasible,
        )
        for i, r in zip(idx, results):
            out[i] = r
    return sorted(rest)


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

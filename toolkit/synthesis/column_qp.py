"""The column QP: one reduced synthesis QP per PC column, solved exactly.

All columns of a timing (when there are at least ``BATCHED_MIN_COLUMNS``) first take the
batched certified active-set steps of :mod:`toolkit.synthesis.active_set` together (one
factorisation of the timing, many right-hand sides); the columns those steps do not certify, and
smaller blocks, are solved one by one by daqp (``batched=False``: every column by daqp). This
module owns the solution record every solver returns (:class:`ColumnSolution`), the daqp
settings and the daqp workspace of a timing. :mod:`toolkit.synthesis.solve` (the public entry
points), :mod:`toolkit.synthesis.gamma` (the bisection of ``gamma="auto"``) and the references
of :mod:`toolkit.synthesis.reference` all import it; it imports none of them.

The workspace is one ``daqp.Model`` per :class:`~toolkit.synthesis.problem.Structure` (the
matrices that depend on the timing only), set up on the first solve and reused for every later
column with that structure; it is held here, keyed weakly on the structure, so it goes away with
the structure and never travels with it when a structure is pickled to a worker.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import daqp
import numpy as np

from visemecap.errors import VisemecapError

from . import active_set
from .problem import Columns, Structure, reduce

#: daqp settings: tight primal tolerance on the unit-norm rows, no proximal regularisation
#: (the reduced Hessian is positive definite thanks to mu∫S''²).
DAQP_SETTINGS = {"primal_tol": 1e-11, "eps_prox": 0.0, "iter_limit": 2000}
#: fewer columns than this go straight to daqp: the batched NumPy steps' fixed Python cost
#: (~0.6 ms a call) was more than daqp's ~25 us a column below it (measured on the benchmark's
#: problems). The compiled steps cost far less a call; the threshold is kept so that this path's
#: results (gamma="auto", the evaluation's take-by-take comparison) stay as they were
BATCHED_MIN_COLUMNS = 32
#: largest violation of the rows the equalities fix before a column is called infeasible
FEASIBILITY_TOL = 1e-9


class SolverError(VisemecapError):
    """The solver failed on a problem that is not known to be infeasible (a bug or numerics)."""


@dataclass
class ColumnSolution:
    """The solution of every column of one :class:`~toolkit.synthesis.problem.Columns` block."""

    x: np.ndarray  # (n_ctrl, m) control points
    status: list  # per column: "optimal" | "infeasible" | "failed: ..."
    iterations: np.ndarray  # (m,)


_WORKSPACES: weakref.WeakKeyDictionary[Structure, daqp.Model] = weakref.WeakKeyDictionary()
_FACTORS: weakref.WeakKeyDictionary[Structure, active_set.Factors] = weakref.WeakKeyDictionary()


def _factors(structure: Structure) -> active_set.Factors:
    fac = _FACTORS.get(structure)
    if fac is None:
        fac = _FACTORS[structure] = active_set.factors(structure.hess_y, structure.g_rows)
    return fac


def _workspace(structure: Structure) -> daqp.Model:
    """The daqp model of ``structure``, set up (free rows) when first needed; every column then
    brings its own linear term and bounds."""
    model = _WORKSPACES.get(structure)
    if model is None:
        model = daqp.Model()
        model.settings = DAQP_SETTINGS
        m_rows, n_free = structure.g_rows.shape
        free = np.full(m_rows, np.inf)
        flag, _ = model.setup(structure.hess_y, np.zeros(n_free), structure.g_rows, free, -free)
        if flag < 0:
            raise SolverError(
                f"daqp setup failed (flag {flag}); the reduced Hessian is not positive definite"
            )
        _WORKSPACES[structure] = model
    return model


def solve_reduced_daqp(
    structure: Structure,
    f: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    batched: bool = True,
) -> tuple[np.ndarray, list, np.ndarray]:
    """Solve the reduced QPs of every column.

    Parameters
    ----------
    f, lower, upper : (n_free, m), (m_kept, m), (m_kept, m) linear terms and row bounds.
    batched : the certified active-set steps first (daqp for the rest), or daqp for all.

    Returns
    -------
    y : (n_free, m) reduced solutions; flags : exit flag per column (daqp's; 1 for a column
    the batched steps certified); iterations : (m,) active-set steps or daqp iterations.
    """
    m = f.shape[1]
    f_t, lo_t, up_t = (np.ascontiguousarray(a.T) for a in (f, lower, upper))
    y = np.empty((structure.null.shape[1], m))
    flags, iters = [1] * m, np.zeros(m, int)
    if structure.g_rows.shape[0] == 0:  # no inequality rows: y = -H^-1 f
        y[:] = -np.linalg.solve(structure.hess_y, f)
        return y, flags, iters
    todo = range(m)
    if batched and m >= BATCHED_MIN_COLUMNS:
        y_t, certified, steps = active_set.solve_stacked(
            _factors(structure), np.zeros(m, np.int64), f_t, lo_t, up_t
        )
        y[:] = y_t.T
        iters[:] = steps
        todo = np.flatnonzero(~certified)
    if not len(todo):
        return y, flags, iters
    model = _workspace(structure)
    cold = np.zeros(structure.g_rows.shape[0], dtype=np.int32)
    for j in todo:
        model.update(f=f_t[j], bupper=up_t[j], blower=lo_t[j], sense=cold)
        yj, _, flag, info = model.solve()
        if flag < 0 and flag != -1:  # not a proof of infeasibility: retry once from scratch
            yj, _, flag, info = daqp.solve(
                structure.hess_y, f_t[j], structure.g_rows, up_t[j], lo_t[j], **DAQP_SETTINGS
            )
        y[:, j] = yj
        flags[j] = flag
        iters[j] = info["iterations"]
    return y, flags, iters


def solve_columns_daqp(structure: Structure, cols: Columns, batched: bool = True) -> ColumnSolution:
    """Solve every column of ``cols`` exactly (see the module docstring for ``batched``)."""
    red = reduce(structure, cols)
    y, flags, iters = solve_reduced_daqp(structure, red.f, red.lower, red.upper, batched)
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

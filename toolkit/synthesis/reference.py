"""Reference solvers on the same formulation as the exact path (control points c, all constraints).

* ``slsqp``: SciPy's SLSQP with analytic gradient and Jacobians, unit-norm rows, ftol 1e-12,
  objective scaled by ``OBJ_SCALE`` (1e3), started from the minimum-norm point meeting the
  equalities. Status "optimal" when SciPy reports
  success (or exit mode 8, its precision limit) and the constraints hold to 1e-6, otherwise
  "failed: <SciPy's message>".
* ``paper``: the iteration of Eqs. 2.8–2.10 with a growing working set::

      dX_obj  = -H^-1 grad Obj(X_j)                     (2.8)
      dX_cstr = -J^+ (J dX_obj + C(X_j))                 (2.9)
      X_j+1   = X_j + dX_obj + dX_cstr                   (2.10)

  J, C: the equality rows and the inequality rows in the working set, C = J X − b. The paper
  prints (2.9) as J^+(J dX_obj − C); with that sign J dX ≠ −C, so we use the sign that makes the
  step meet the linearised constraints (as in Witkin & Kass's spacetime constraints). Rows
  violated after a step join the working set at the violated bound; the iteration stops when
  every constraint holds and the step no longer changes X. Its fixed point is the *Euclidean*
  projection of the unconstrained minimiser onto the working set, not the QP optimum, so its
  objective is usually higher: status "converged" (not "optimal") when it ends feasible.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from .column_qp import ColumnSolution
from .problem import Columns, Structure, reduce, row_bounds

SLSQP_OPTIONS = {"ftol": 1e-12, "maxiter": 1000}
#: SLSQP stops on absolute changes of f; objectives of PC curves in mm are ~1e-4..1e-2, where an
#: unscaled run stopped early (relative errors up to 3e-5 on the benchmark); x1e3 fixes that.
OBJ_SCALE = 1e3
PAPER_MAX_ITER = 200
#: clarabel's gap and feasibility tolerances (its KKT-ratio tolerance 100x these), each next one
#: where it does not reach the one before; see :func:`solve_columns_clarabel` for why not 1e-12
CLARABEL_TOLS = (1e-13, 1e-12, 1e-10, 1e-8)
CLARABEL_TOL = CLARABEL_TOLS[0]
TOL = 1e-6


def _unit_ineq(structure: Structure, cols: Columns, j: int):
    """Unit-norm one-sided rows A x <= b for column j (finite bounds only)."""
    lo, hi = row_bounds(structure, cols)
    rows = structure.ineq_rows
    norm = np.linalg.norm(rows, axis=1)
    norm = np.where(norm > 0, norm, 1.0)
    unit = rows / norm[:, None]
    up, lw = hi[:, j] / norm, lo[:, j] / norm
    fu, fl = np.isfinite(up), np.isfinite(lw)
    return np.vstack((unit[fu], -unit[fl])), np.concatenate((up[fu], -lw[fl]))


def solve_columns_slsqp(structure: Structure, cols: Columns):
    x0 = reduce(structure, cols).x0
    hess = structure.hessian
    n_ctrl, m = x0.shape
    xs = np.empty_like(x0)
    status, iters = [], np.zeros(m, int)
    e, e_rhs = structure.eq_rows, cols.eq_rhs
    for j in range(m):
        lin = -2.0 * structure.b_targets.T @ cols.goal[:, j]
        a, b = _unit_ineq(structure, cols, j)
        rhs = e_rhs[:, j]
        cons = []
        if len(e):
            cons.append({"type": "eq", "fun": lambda x, r=rhs: e @ x - r, "jac": lambda x: e})
        if len(a):
            cons.append(
                {"type": "ineq", "fun": lambda x, a=a, b=b: b - a @ x, "jac": lambda x, a=a: -a}
            )
        sc = OBJ_SCALE
        res = minimize(
            lambda x, sc=sc, lin=lin: (sc * (0.5 * x @ hess @ x + lin @ x), sc * (hess @ x + lin)),
            x0[:, j],
            jac=True,
            method="SLSQP",
            constraints=cons,
            options=SLSQP_OPTIONS,
        )
        xs[:, j] = res.x
        iters[j] = res.nit
        worst = max(np.abs(e @ res.x - rhs).max(initial=0), (a @ res.x - b).max(initial=0))
        # exit mode 8 (no descent direction in the line search) at a feasible point is SLSQP
        # reaching its precision limit; it counts as a success (the benchmark then measures
        # how close that point is to the optimum)
        done = res.success or res.status == 8
        status.append(
            "optimal" if done and worst <= TOL else f"failed: {res.message} (violation {worst:.2g})"
        )
    return ColumnSolution(xs, status, iters)


def solve_columns_paper(structure: Structure, cols: Columns):
    x_init = reduce(structure, cols).x0
    hess = structure.hessian
    h_inv = np.linalg.inv(hess)
    e, e_rhs = structure.eq_rows, cols.eq_rhs
    n_ctrl, m = x_init.shape
    xs = np.empty_like(x_init)
    status, iters = [], np.zeros(m, int)
    for j in range(m):
        lin = -2.0 * structure.b_targets.T @ cols.goal[:, j]
        a, b = _unit_ineq(structure, cols, j)
        working: list[int] = []
        x = x_init[:, j].copy()
        state = "failed: iteration limit"
        for it in range(PAPER_MAX_ITER):
            d_obj = -h_inv @ (hess @ x + lin)  # (2.8)
            jac = np.vstack((e, a[working]))
            c = jac @ x - np.concatenate((e_rhs[:, j], b[working]))
            d_cstr = (
                -np.linalg.lstsq(jac, jac @ d_obj + c, rcond=None)[0] if len(jac) else 0.0
            )  # (2.9)
            x_new = x + d_obj + d_cstr  # (2.10)
            viol = np.flatnonzero(a @ x_new - b > TOL) if len(a) else np.zeros(0, int)
            fresh = [k for k in viol if k not in working]
            step = np.linalg.norm(x_new - x)
            x = x_new
            iters[j] = it + 1
            if fresh:
                working += fresh
                continue
            if len(viol):
                state = "failed: constraints in the working set conflict"
                break
            if step <= 1e-12 * max(1.0, np.linalg.norm(x)):
                state = "converged"
                break
        xs[:, j] = x
        status.append(state)
    return ColumnSolution(xs, status, iters)


def solve_columns_clarabel(structure: Structure, cols: Columns):
    """The same QP by clarabel (interior point, tolerances 1e-13, or the next of
    ``CLARABEL_TOLS`` where it does not reach those): an independent solver for tests and the
    benchmark.
    clarabel is a development dependency (``pip install .[dev]``).

    Status "optimal" only when clarabel reports "Solved": "AlmostSolved" means only its reduced
    tolerances (5e-5 by default) were met (at tolerances 1e-14 one of the benchmark's problems
    ended so, 3.5e-3 off the optimum). At tolerances 1e-12 clarabel stopped "Solved" up to
    7e-9 (relative) above the exact optimum (the KKT point of the active set, solved in
    rational arithmetic) on two of the benchmark's problems: an interior point not yet
    converged. At 1e-13 it solves all 1087 feasible ones within 7.3e-10 of daqp's optimum;
    some small random problems it solves only at 1e-10 (within 3e-10 of daqp's optimum)."""
    import clarabel
    from scipy import sparse

    n_ctrl, m = structure.n_ctrl, cols.m
    xs = np.empty((n_ctrl, m))
    status, iters = [], np.zeros(m, int)
    hess = sparse.triu(sparse.csc_matrix(structure.hessian)).tocsc()
    settings = []
    for tol in CLARABEL_TOLS:
        s = clarabel.DefaultSettings()
        s.verbose = False
        s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = tol
        s.tol_ktratio = 100 * tol
        settings.append(s)
    e = structure.eq_rows
    for j in range(m):
        lin = -2.0 * structure.b_targets.T @ cols.goal[:, j]
        a, b = _unit_ineq(structure, cols, j)
        for s in settings:  # the tightest tolerances clarabel reaches ("Solved")
            sol = clarabel.DefaultSolver(
                hess,
                lin,
                sparse.csc_matrix(np.vstack((e, a))),
                np.concatenate((cols.eq_rhs[:, j], b)),
                [clarabel.ZeroConeT(len(e)), clarabel.NonnegativeConeT(len(a))],
                s,
            ).solve()
            if str(sol.status) == "Solved":
                break
        xs[:, j] = np.array(sol.x)
        iters[j] = sol.iterations
        status.append(
            "optimal" if str(sol.status) == "Solved" else f"failed: clarabel {sol.status}"
        )
    return ColumnSolution(xs, status, iters)

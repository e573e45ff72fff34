"""Explaining an infeasible synthesis: which constraint groups and targets conflict.

The constraints are split into *items* (the start and end boundary conditions, each target's
range, each target's zero-acceleration condition, each segment's local acceleration limit, the
global gamma). A deletion filter over the items, each step a feasibility test (daqp on the
distinct unit-norm rows, HiGHS when daqp is inconclusive), leaves an irreducible infeasible
subset: those items conflict, and removing any one of them makes the rest feasible. When gamma
is among them, a further LP gives the smallest gamma the other constraints allow.
"""

from __future__ import annotations

import daqp
import numpy as np
from scipy.optimize import linprog

from visemecap.errors import InfeasibleError

from . import bspline
from .model import GROUP_TITLES, SynthesisConfig, Targets
from .problem import Columns, Structure

LP_OPTIONS = {"primal_feasibility_tolerance": 1e-9, "dual_feasibility_tolerance": 1e-9}
DAQP_FEAS = {"primal_tol": 1e-11, "eps_prox": 0.0, "iter_limit": 5000}
FEAS_TOL = 1e-12
TRY_ORDER = ("zero_accel", "ranges", "local_accel", "boundary", "global_accel")


class SynthesisInfeasibleError(InfeasibleError):
    """Infeasible synthesis. Attributes: ``groups`` (constraint group names), ``target_indices``
    (0-based), ``pc`` (0-based column of the targets), ``items`` ((group, index) pairs) and
    ``min_gamma`` (smallest feasible gamma given the other constraints, or None)."""

    def __init__(self, message, groups, target_indices, pc, items, min_gamma=None):
        super().__init__(message)
        self.groups = tuple(groups)
        self.target_indices = tuple(target_indices)
        self.pc = pc
        self.items = tuple(items)
        self.min_gamma = min_gamma


class DeferredInfeasibleError(SynthesisInfeasibleError):
    """An infeasible synthesis whose diagnosis (a deletion filter of feasibility problems and an
    LP, milliseconds each) is made on first use of its message or any attribute, so a batch that
    only counts its infeasible problems does not pay for explaining them. ``make()`` returns the
    :class:`SynthesisInfeasibleError`; pickling makes it and sends that."""

    def __init__(self, make):
        Exception.__init__(self)
        self._make, self._made = make, None

    def diagnosis(self) -> SynthesisInfeasibleError:
        if self._made is None:
            self._made, self._make = self._make(), None
        return self._made

    groups = property(lambda self: self.diagnosis().groups)
    target_indices = property(lambda self: self.diagnosis().target_indices)
    pc = property(lambda self: self.diagnosis().pc)
    items = property(lambda self: self.diagnosis().items)
    min_gamma = property(lambda self: self.diagnosis().min_gamma)
    args = property(lambda self: self.diagnosis().args)

    def __str__(self) -> str:
        return str(self.diagnosis())

    def __reduce__(self):
        d = self.diagnosis()
        return _rebuild, (str(d), d.groups, d.target_indices, d.pc, d.items, d.min_gamma)


def _rebuild(*args) -> SynthesisInfeasibleError:
    return SynthesisInfeasibleError(*args)


class _Rows:
    """The distinct constraint rows in the control points (unit length), for one column:
    values at the targets, value and velocity at the domain ends, acceleration at the knots.
    A boundary value at an instant that is also a target shares that target's row."""

    def __init__(self, structure: Structure):
        kv, knots, t = structure.knot_vector, structure.knots, structure.times_s
        ends = knots[[0, -1]]
        raw = np.vstack(
            (
                structure.b_targets,
                bspline.basis(kv, ends),
                bspline.basis(kv, ends, 1),
                structure.d2_knots,
            )
        )
        self.norm = np.linalg.norm(raw, axis=1)
        self.rows = raw / np.where(self.norm > 0, self.norm, 1.0)[:, None]
        n = len(t)
        self.n = len(raw)
        self.val = np.arange(n)
        self.end_val = [n, n + 1]
        for side, when in enumerate(ends):  # share the row of a target at a domain end
            hit = np.flatnonzero(np.isclose(t, when, rtol=0, atol=1e-12))
            if len(hit):
                self.end_val[side] = int(hit[0])
        self.end_vel = [n + 2, n + 3]
        self.acc = n + 4 + np.arange(len(knots))
        self.knot_of_target = np.searchsorted(knots, t - 1e-12)


def _items(
    structure: Structure,
    cols: Columns,
    targets: Targets,
    config: SynthesisConfig,
    pc: int,
    rows: _Rows,
) -> list:
    """(group, index, row indices, lower, upper) per item; bounds in raw units."""
    items = []
    bv = cols.boundary_values[:, 0]
    if config.boundary:
        for side, name in enumerate(("start", "end")):
            r = [rows.end_val[side], rows.end_vel[side], rows.acc[-1 if side else 0]]
            v = np.array([bv[side], 0.0, 0.0])
            items.append(("boundary", name, np.array(r), v, v))
    if config.zero_accel:
        for i in range(structure.n_targets):
            items.append(
                ("zero_accel", i, rows.acc[[rows.knot_of_target[i]]], np.zeros(1), np.zeros(1))
            )
    if config.ranges:
        for i in range(structure.n_targets):
            items.append(("ranges", i, rows.val[[i]], cols.lower[[i], 0], cols.upper[[i], 0]))
    if config.local_accel and targets.accel_bounds is not None:
        lam = targets.accel_bounds[:, pc]
        for s in range(len(lam)):
            if np.isfinite(lam[s]):
                sel = rows.acc[structure.knot_in_segment[:, s]]
                items.append(
                    ("local_accel", s, sel, np.full(len(sel), -lam[s]), np.full(len(sel), lam[s]))
                )
    if config.global_accel and np.isfinite(cols.gamma[0]):
        g = cols.gamma[0]
        items.append(
            ("global_accel", None, rows.acc, np.full(len(rows.acc), -g), np.full(len(rows.acc), g))
        )
    return items


def _bounds(items, rows: _Rows):
    lo, hi = np.full(rows.n, -np.inf), np.full(rows.n, np.inf)
    for it in items:
        np.maximum.at(lo, it[2], it[3])
        np.minimum.at(hi, it[2], it[4])
    return lo, hi


def _feasible(items, rows: _Rows) -> bool:
    """Feasibility of the items' constraints: daqp on min |c|² (the same active-set machinery
    and tolerance as the solve), HiGHS as a fallback when daqp is inconclusive."""
    lo, hi = _bounds(items, rows)
    if np.any(lo > hi + FEAS_TOL * np.maximum(1.0, np.abs(hi))):
        return False
    use = np.isfinite(lo) | np.isfinite(hi)
    a = rows.rows[use]
    scale = rows.norm[use]
    lo_s, hi_s = lo[use] / scale, hi[use] / scale
    sense = np.where(lo_s == hi_s, 5, 0).astype(np.int32)
    n = a.shape[1]
    _, _, flag, _ = daqp.solve(np.eye(n), np.zeros(n), a, hi_s, lo_s, sense, **DAQP_FEAS)
    if flag >= 1:
        return True
    if flag == -1:
        return False
    fu, fl = np.isfinite(hi_s) & (sense == 0), np.isfinite(lo_s) & (sense == 0)
    eq = sense == 5
    res = linprog(
        np.zeros(n),
        A_ub=np.vstack((a[fu], -a[fl])),
        b_ub=np.concatenate((hi_s[fu], -lo_s[fl])),
        A_eq=a[eq] if eq.any() else None,
        b_eq=hi_s[eq] if eq.any() else None,
        bounds=(None, None),
        method="highs",
        options=LP_OPTIONS,
    )
    return res.status == 0


def _min_gamma(items, rows: _Rows) -> float | None:
    """Smallest gamma the non-global items allow (LP in [c, gamma], HiGHS)."""
    lo, hi = _bounds([it for it in items if it[0] != "global_accel"], rows)
    a = rows.rows * rows.norm[:, None]
    n = a.shape[1]
    acc = a[rows.acc]
    one = -np.ones((len(acc), 1))
    eq = np.isfinite(lo) & (lo == hi)
    fu, fl = np.isfinite(hi) & ~eq, np.isfinite(lo) & ~eq
    pad = lambda m: np.hstack((m, np.zeros((len(m), 1))))  # noqa: E731
    a_ub = np.vstack((np.hstack((acc, one)), np.hstack((-acc, one)), pad(a[fu]), pad(-a[fl])))
    b_ub = np.concatenate((np.zeros(2 * len(acc)), hi[fu], -lo[fl]))
    cost = np.zeros(n + 1)
    cost[-1] = 1.0
    res = linprog(
        cost,
        A_ub=a_ub,
        b_ub=b_ub,
        A_eq=pad(a[eq]) if eq.any() else None,
        b_eq=hi[eq] if eq.any() else None,
        bounds=[(None, None)] * n + [(0, None)],
        method="highs",
        options=LP_OPTIONS,
    )
    return float(res.x[-1]) if res.status == 0 else None


def _describe(targets: Targets, i: int) -> str:
    name = f" {targets.labels[i]}" if targets.labels else ""
    return f"{i}{name} ({targets.times_s[i]:.3f} s)"


def diagnose(
    structure: Structure, cols: Columns, targets: Targets, config: SynthesisConfig, pc: int = 0
) -> SynthesisInfeasibleError:
    """Build the error for one infeasible column (``cols`` has one column)."""
    rows = _Rows(structure)
    items = _items(structure, cols, targets, config, pc, rows)
    order = sorted(range(len(items)), key=lambda k: TRY_ORDER.index(items[k][0]))
    keep = set(range(len(items)))
    if not _feasible(items, rows):
        for k in order:
            trial = keep - {k}
            if not _feasible([items[j] for j in sorted(trial)], rows):
                keep = trial
        core = [items[k] for k in sorted(keep)]
    else:
        core = items  # borderline: infeasible at the QP's tolerance only; report everything on
    groups = [g for g in TRY_ORDER if any(it[0] == g for it in core)]
    targets_hit: set[int] = set()
    parts = []
    for g in ("ranges", "zero_accel", "local_accel", "boundary", "global_accel"):
        sel = [it[1] for it in core if it[0] == g]
        if not sel:
            continue
        title = GROUP_TITLES[g]
        if g in ("ranges", "zero_accel"):
            targets_hit.update(sel)
            parts.append(f"{title} at targets " + ", ".join(_describe(targets, i) for i in sel))
        elif g == "local_accel":
            for s in sel:
                targets_hit.update((s, s + 1))
            parts.append(
                f"{title} on segments "
                + ", ".join(f"{s}-{s + 1} (lambda={targets.accel_bounds[s, pc]:.4g})" for s in sel)
            )
        elif g == "boundary":
            parts.append(f"{title} at the " + " and ".join(sel))
        else:
            parts.append(f"{title} = {cols.gamma[0]:.6g}")
    min_gamma = _min_gamma(items, rows) if "global_accel" in groups else None
    hint = "Loosen one of them (widen those ranges, raise the limits or switch a group off)"
    if min_gamma is not None:
        hint += f"; the smallest feasible gamma here is {min_gamma:.6g} (gamma='auto' finds it)"
    which = f" for PC {pc + 1}" if targets.n_pcs > 1 else ""
    msg = (
        f"synthesis is infeasible{which}: these constraints conflict: "
        + "; ".join(parts)
        + f". {hint}."
    )
    return SynthesisInfeasibleError(
        msg, groups, sorted(targets_hit), pc, [(it[0], it[1]) for it in core], min_gamma
    )

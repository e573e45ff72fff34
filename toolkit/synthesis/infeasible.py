"""Explaining an infeasible synthesis: which constraint groups and targets conflict.

The constraints are split into *items* (the start and end boundary conditions, each target's
range, each target's zero-acceleration condition, each segment's local acceleration limit, the
global gamma). A deletion filter over the items, each step a feasibility LP (HiGHS, unit-norm
rows), leaves an irreducible infeasible subset: those items conflict, and removing any one of
them makes the rest feasible. When gamma is among them, a further LP gives the smallest gamma
the other constraints allow.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from visemecap.errors import InfeasibleError

from .model import GROUP_TITLES, SynthesisConfig, Targets
from .problem import Columns, Structure, local_bound_per_knot

LP_OPTIONS = {"primal_feasibility_tolerance": 1e-9, "dual_feasibility_tolerance": 1e-9}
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


def _items(structure: Structure, cols: Columns, targets: Targets, config: SynthesisConfig,
           pc: int) -> list:
    """(group, index, eq_rows, eq_rhs, ineq_rows, lower, upper) per item, x-space, unit rows."""
    items = []
    kinds = structure.eq_kind
    for side in ("start", "end"):
        r = [k for k, (g, w) in enumerate(kinds) if g == "boundary" and w.startswith(side)]
        if r:
            items.append(("boundary", side, structure.eq_rows[r], cols.eq_rhs[r, 0], None, None, None))
    for k, (g, i) in enumerate(kinds):
        if g == "zero_accel":
            items.append(("zero_accel", i, structure.eq_rows[[k]], cols.eq_rhs[[k], 0], None, None, None))
    if config.ranges:
        for i in range(structure.n_targets):
            row = structure.b_targets[[i]]
            items.append(("ranges", i, None, None, row, cols.lower[[i], 0], cols.upper[[i], 0]))
    d2 = structure.d2_knots
    norm = np.linalg.norm(d2, axis=1)
    unit = d2 / np.where(norm > 0, norm, 1)[:, None]
    if config.local_accel and targets.accel_bounds is not None:
        lam = targets.accel_bounds[:, pc]
        for s in range(len(lam)):
            if np.isfinite(lam[s]):
                sel = structure.knot_in_segment[:, s]
                b = lam[s] / norm[sel]
                items.append(("local_accel", s, None, None, unit[sel], -b, b))
    if config.global_accel and np.isfinite(cols.gamma[0]):
        b = cols.gamma[0] / norm
        items.append(("global_accel", None, None, None, unit, -b, b))
    return items


def _stack(items):
    eq = [it for it in items if it[2] is not None]
    iq = [it for it in items if it[4] is not None]
    a_eq = np.vstack([it[2] for it in eq]) if eq else None
    b_eq = np.concatenate([it[3] for it in eq]) if eq else None
    rows = np.vstack([it[4] for it in iq]) if iq else None
    lo = np.concatenate([it[5] for it in iq]) if iq else None
    hi = np.concatenate([it[6] for it in iq]) if iq else None
    return a_eq, b_eq, rows, lo, hi


def _feasible(items, n_ctrl: int) -> bool:
    a_eq, b_eq, rows, lo, hi = _stack(items)
    a_ub = b_ub = None
    if rows is not None:
        fin_hi, fin_lo = np.isfinite(hi), np.isfinite(lo)
        a_ub = np.vstack((rows[fin_hi], -rows[fin_lo]))
        b_ub = np.concatenate((hi[fin_hi], -lo[fin_lo]))
    res = linprog(np.zeros(n_ctrl), A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq,
                  bounds=(None, None), method="highs", options=LP_OPTIONS)
    return res.status == 0


def _min_gamma(items, structure: Structure) -> float | None:
    """Smallest gamma the non-global items allow (LP in [c, gamma])."""
    rest = [it for it in items if it[0] != "global_accel"]
    a_eq, b_eq, rows, lo, hi = _stack(rest)
    n = structure.n_ctrl
    d2 = structure.d2_knots
    blocks, rhs = [np.hstack((d2, -np.ones((len(d2), 1)))), np.hstack((-d2, -np.ones((len(d2), 1))))], \
        [np.zeros(len(d2)), np.zeros(len(d2))]
    if rows is not None:
        fin_hi, fin_lo = np.isfinite(hi), np.isfinite(lo)
        blocks += [np.hstack((rows[fin_hi], np.zeros((fin_hi.sum(), 1)))),
                   np.hstack((-rows[fin_lo], np.zeros((fin_lo.sum(), 1))))]
        rhs += [hi[fin_hi], -lo[fin_lo]]
    cost = np.zeros(n + 1)
    cost[-1] = 1.0
    a_eq = None if a_eq is None else np.hstack((a_eq, np.zeros((len(a_eq), 1))))
    res = linprog(cost, A_ub=np.vstack(blocks), b_ub=np.concatenate(rhs), A_eq=a_eq, b_eq=b_eq,
                  bounds=[(None, None)] * n + [(0, None)], method="highs", options=LP_OPTIONS)
    return float(res.x[-1]) if res.status == 0 else None


def _describe(targets: Targets, i: int) -> str:
    name = f" {targets.labels[i]}" if targets.labels else ""
    return f"{i}{name} ({targets.times_s[i]:.3f} s)"


def diagnose(structure: Structure, cols: Columns, targets: Targets, config: SynthesisConfig,
             pc: int = 0) -> SynthesisInfeasibleError:
    """Build the error for one infeasible column (``cols`` has one column)."""
    items = _items(structure, cols, targets, config, pc)
    order = sorted(range(len(items)), key=lambda k: TRY_ORDER.index(items[k][0]))
    keep = set(range(len(items)))
    if not _feasible(items, structure.n_ctrl):
        for k in order:
            trial = keep - {k}
            if not _feasible([items[j] for j in sorted(trial)], structure.n_ctrl):
                keep = trial
        core = [items[k] for k in sorted(keep)]
    else:
        core = items   # borderline: infeasible at the QP's tolerance only; report everything on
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
            parts.append(f"{title} on segments " + ", ".join(
                f"{s}-{s + 1} (lambda={targets.accel_bounds[s, pc]:.4g})" for s in sel))
        elif g == "boundary":
            parts.append(f"{title} at the " + " and ".join(sel))
        else:
            parts.append(f"{title} = {cols.gamma[0]:.6g}")
    min_gamma = _min_gamma(items, structure) if "global_accel" in groups else None
    hint = "Loosen one of them (widen those ranges, raise the limits or switch a group off)"
    if min_gamma is not None:
        hint += f"; the smallest feasible gamma here is {min_gamma:.6g} (gamma='auto' finds it)"
    which = f" for PC {pc + 1}" if targets.n_pcs > 1 else ""
    msg = f"synthesis is infeasible{which}: these constraints conflict: " + "; ".join(parts) + \
        f". {hint}."
    return SynthesisInfeasibleError(msg, groups, sorted(targets_hit), pc,
                                    [(it[0], it[1]) for it in core], min_gamma)

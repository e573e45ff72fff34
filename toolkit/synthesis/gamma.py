"""Choosing gamma, the global acceleration limit of Eq. 2.6.

Two documented ways (docs/synthesis.md):

* ``gamma="auto"`` (:func:`auto_gamma`): per PC, the smallest gamma for which the other
  constraints switched on can still be met, found by bisection on [0, g_free] where g_free is the
  largest |S''| of the solution without the global limit. The returned value is feasible and
  within ``rtol`` (0.1 %) of the true minimum. This is the most damped curve the ranges allow.
* a data-driven default (:func:`gamma_from_curves`): a percentile (default 95th) of |S''| of
  recorded curves of the same speaker and speed, S'' estimated with a Savitzky–Golay filter
  (quintic, 50 ms window).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from scipy.signal import savgol_filter

from visemecap.errors import InputError

from .column_qp import solve_columns_daqp
from .infeasible import diagnose
from .model import SynthesisConfig, Targets
from .problem import Structure, build_columns

AUTO_RTOL = 1e-3


def _solve(structure: Structure, targets: Targets, config: SynthesisConfig, gamma: np.ndarray):
    cols = build_columns(structure, targets, config, gamma)
    return cols, solve_columns_daqp(structure, cols)


def auto_gamma(
    structure: Structure, targets: Targets, config: SynthesisConfig, rtol: float = AUTO_RTOL
) -> np.ndarray:
    """Smallest feasible gamma per PC (within ``rtol``), shape ``(n_pcs,)``.

    Raises
    ------
    InfeasibleError
        when the problem is infeasible even without the global limit (the error names the
        groups that conflict).
    """
    p = targets.n_pcs
    free_cfg = config.with_(global_accel=False, gamma=None)
    cols, sol = _solve(structure, targets, free_cfg, np.full(p, np.nan))
    for j, s in enumerate(sol.status):
        if s == "infeasible":
            raise diagnose(structure, cols.select(j), targets, free_cfg, pc=j)
    hi = np.abs(structure.d2_knots @ sol.x).max(axis=0) * (1 + 1e-9) + 1e-300
    lo = np.zeros(p)
    cfg = config.with_(gamma=0.0)
    _, sol0 = _solve(structure, targets, cfg, lo)
    hi = np.where([s == "optimal" for s in sol0.status], 0.0, hi)
    floor = 1e-12 * hi.max()
    for _ in range(200):
        todo = (hi - lo > rtol * hi) & (hi > floor)
        if not todo.any():
            break
        mid = np.where(todo, 0.5 * (lo + hi), hi)
        _, sol = _solve(structure, targets, cfg, mid)
        ok = np.array([s == "optimal" for s in sol.status])
        hi = np.where(todo & ok, mid, hi)
        lo = np.where(todo & ~ok, mid, lo)
    return hi


def _curve_arrays(curve) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(curve, "times_s"):
        times, values = curve.times_s, getattr(curve, "pcs", getattr(curve, "values", None))
    else:
        times, values = curve
    times = np.asarray(times, float)
    values = np.asarray(values, float)
    if values.ndim == 1:
        values = values[:, None]
    if values.shape[0] != times.shape[0]:
        raise InputError(f"curve: {times.shape[0]} times but {values.shape[0]} values")
    return times, values


def acceleration(
    times_s: np.ndarray, values: np.ndarray, window_s: float = 0.05, polyorder: int = 5
) -> np.ndarray:
    """S'' of a uniformly sampled curve, (n, n_pcs), by a Savitzky–Golay filter of ``window_s``."""
    dt = float(np.median(np.diff(times_s)))
    if not dt > 0:
        raise InputError("curve: times must increase")
    win = max(polyorder + 2, int(round(window_s / dt)) | 1)
    if win > len(times_s):
        win = len(times_s) if len(times_s) % 2 else len(times_s) - 1
    if win <= polyorder:
        raise InputError(f"curve: {len(times_s)} samples are too few to estimate S''")
    return savgol_filter(values, win, polyorder, deriv=2, delta=dt, axis=0)


def gamma_from_curves(
    curves: Iterable, percentile: float = 95.0, window_s: float = 0.05, polyorder: int = 5
) -> np.ndarray:
    """Data-driven gamma: the ``percentile`` of |S''| pooled over recorded curves, per PC.

    Parameters
    ----------
    curves : iterable of ``(times_s (n,), values (n,) or (n, n_pcs))`` pairs, or objects with
        ``times_s`` and ``pcs`` (e.g. the analysis file's ``TakeCurves``) — one speaker and one
        speed. Each curve must be uniformly sampled.
    percentile : in [0, 100]; 95 by default (chosen a priori, not tuned on an evaluation).
    window_s, polyorder : Savitzky–Golay window (s; 50 ms ≈ 15 frames at 300 fps) and degree
        (5): within 1 % of the true |S''| for movements up to ~8 Hz, noise above that damped.

    Returns
    -------
    (n_pcs,) gamma in value units per s².
    """
    acc = [np.abs(acceleration(*_curve_arrays(c), window_s, polyorder)) for c in curves]
    if not acc:
        raise InputError("gamma_from_curves: no curves given")
    widths = {a.shape[1] for a in acc}
    if len(widths) != 1:
        raise InputError(
            f"gamma_from_curves: curves have different numbers of PCs {sorted(widths)}"
        )
    return np.percentile(np.vstack(acc), percentile, axis=0)

"""Independent check of a synthesised curve against the constraints it was asked to meet.

Evaluates the spline itself (not the QP rows) on a dense grid, so it also catches errors in the
assembly: accelerations are checked at ``per_interval`` points inside every knot interval, not
only at the knots.
"""

from __future__ import annotations

import numpy as np

from .model import SynthesisResult


def constraint_violations(result: SynthesisResult, per_interval: int = 20) -> dict[str, float]:
    """Largest violation of each constraint group switched on, per group (0 when met).

    Units: ranges and boundary values in value units; boundary velocity and acceleration as the
    value change they would cause over one mean knot interval h (v·h, a·h²); accelerations
    relative to their bound (|S''|/bound − 1); zero acceleration at targets relative to the
    largest |S''| of the curve.
    """
    tg, on = result.targets, set(result.constraints)
    kv = result.knots
    knots = np.unique(kv)
    h = float(np.mean(np.diff(knots)))
    frac = np.linspace(0.0, 1.0, per_interval + 1)[:-1]
    grid = np.append((knots[:-1, None] + np.diff(knots)[:, None] * frac).ravel(), knots[-1])
    acc = result.evaluate(grid, 2)  # (n_grid, n_pcs)
    out: dict[str, float] = {}
    if "ranges" in on:
        s = result.evaluate(tg.times_s)
        out["ranges"] = float(max(0.0, np.max(s - tg.upper), np.max(tg.lower - s)))
    if "boundary" in on:
        ends = np.array(result.domain_s)
        val = np.abs(result.evaluate(ends) - np.vstack((result.start_value, result.end_value)))
        vel = np.abs(result.evaluate(ends, 1)) * h
        ac = np.abs(result.evaluate(ends, 2)) * h * h
        out["boundary"] = float(max(val.max(), vel.max(), ac.max()))
    if "zero_accel" in on:
        scale = np.maximum(np.abs(acc).max(axis=0), 1e-300)
        out["zero_accel"] = float(np.max(np.abs(result.evaluate(tg.times_s, 2)) / scale))
    if "global_accel" in on:
        g = result.gamma
        rel = np.abs(acc) / np.where(g > 0, g, 1.0) - np.where(g > 0, 1.0, 0.0)
        out["global_accel"] = float(max(0.0, rel.max()))
    if "local_accel" in on and tg.accel_bounds is not None:
        worst = 0.0
        for i in range(tg.n_targets - 1):
            seg = (grid >= tg.times_s[i]) & (grid <= tg.times_s[i + 1])
            lam = tg.accel_bounds[i]
            fin = np.isfinite(lam)
            if seg.any() and fin.any():
                rel = np.abs(acc[seg][:, fin]) / np.where(lam[fin] > 0, lam[fin], 1.0) - np.where(
                    lam[fin] > 0, 1.0, 0.0
                )
                worst = max(worst, float(rel.max()))
        out["local_accel"] = worst
    return out


def max_violation(result: SynthesisResult, per_interval: int = 20) -> float:
    """The largest entry of :func:`constraint_violations` (0 when every constraint holds)."""
    return max(constraint_violations(result, per_interval).values(), default=0.0)

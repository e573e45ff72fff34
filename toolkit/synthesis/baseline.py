"""The spline interpolation baseline of Table 4 ("spline" experiments 0 and 4–6).

A cubic B-spline on the same knots as the constraint model (:mod:`toolkit.synthesis.bspline`)
that passes exactly through every target centre, meets the same boundary conditions (Table 1:
start/end value, zero velocity and zero acceleration) and has no range or acceleration
constraint. Among all such splines it is the one with the least h³∫S''² dt (the same smoothness
measure as the QP), which makes it unique:

    minimise c^T P c   subject to   B(t_i) c = V_i,   boundary rows c = epsilon.

Solved by the null-space method once per timing, for every PC and take with that timing.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from visemecap.errors import InfeasibleError

from .model import SynthesisConfig, SynthesisResult, Targets
from .problem import _per_pc, boundary_rows, split_equalities, timing


def _timing_matrices(targets: Targets, config: SynthesisConfig):
    knots, kv, b_t, d2_k, _, gram, _, _ = timing(targets, config.knots_per_gap)
    rows = [b_t]
    if config.boundary:
        rows.append(boundary_rows(knots, d2_k))
    e = np.vstack(rows)
    scale = np.linalg.norm(e, axis=1)
    e = e / scale[:, None]
    null, particular, _ = split_equalities(e)  # a target at a domain end repeats a row
    reduced = null.T @ gram @ null
    return kv, b_t, gram, scale, null, particular, reduced, e


def spline_baseline_batch(
    problems: Sequence[Targets], config: SynthesisConfig = SynthesisConfig()
) -> list[SynthesisResult]:
    """Baseline curves for many utterances; the matrices are built once per distinct timing.

    Uses ``config.boundary``, ``start_value``, ``end_value``, ``knots_per_gap`` and ``mu``
    (recorded only: the baseline interpolates exactly). Returns results with
    ``solver="spline"`` and ``constraints=("boundary",)`` (or ``()``).
    """
    cache: dict = {}
    out = []
    for targets in problems:
        key = (
            targets.times_s.tobytes(),
            targets.start_s,
            targets.end_s,
            config.knots_per_gap,
            config.boundary,
        )
        if key not in cache:
            cache[key] = _timing_matrices(targets, config)
        kv, b_t, gram, scale, null, particular, reduced, e = cache[key]
        p = targets.n_pcs
        start = _per_pc("start_value", config.start_value, p, targets.centre[0])
        end = _per_pc("end_value", config.end_value, p, targets.centre[-1])
        rhs = [targets.centre]
        if config.boundary:  # rows: S, S, S', S', S'', S'' at start, end
            rhs += [np.vstack((start, end)), np.zeros((4, p))]
        rhs = np.vstack(rhs) / scale[:, None]
        x0 = particular @ rhs
        bad = np.abs(e @ x0 - rhs).max(axis=0) > 1e-9
        if bad.any():
            raise InfeasibleError(
                f"spline baseline: a target at a domain end ({targets.start_s:.6g} or "
                f"{targets.end_s:.6g} s) has a centre other than the boundary value there "
                f"(PC {int(np.argmax(bad)) + 1}); move the domain or set the boundary value"
            )
        if null.shape[1]:
            x = x0 - null @ np.linalg.solve(reduced, null.T @ gram @ x0)
        else:
            x = x0
        fit = np.sum((b_t @ x - targets.centre) ** 2, axis=0)
        smooth = config.mu * np.einsum("im,ij,jm->m", x, gram, x)
        out.append(
            SynthesisResult(
                knots=kv.copy(),
                degree=3,
                control_points=x,
                status="optimal",
                pc_status=("optimal",) * p,
                objective=fit + smooth,
                fit=fit,
                smoothness=smooth,
                gamma=np.full(p, np.nan),
                mu=config.mu,
                constraints=("boundary",) if config.boundary else (),
                solver="spline",
                targets=targets,
                config=config,
                start_value=start,
                end_value=end,
                iterations=np.zeros(p, int),
            )
        )
    return out


def spline_baseline(
    targets: Targets, config: SynthesisConfig = SynthesisConfig()
) -> SynthesisResult:
    """Baseline curve through the target centres (see module docstring)."""
    return spline_baseline_batch([targets], config)[0]

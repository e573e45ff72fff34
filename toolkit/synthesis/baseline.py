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

from . import bspline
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


def spline_control_points_stacked(
    problems: Sequence[Targets], configs: Sequence[SynthesisConfig]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Knot vector (L,) and control points (n_ctrl, n_pcs) of the baseline of every problem
    (``configs``: one per problem):
    the curves of :func:`spline_baseline_batch` (the same unique spline, to rounding), with the
    matrices of all problems with the same number of targets, PCs, ``knots_per_gap`` and
    ``boundary`` built as stacks (leading
    axis = problem; QR of the equality rows instead of the per-timing SVD).

    A group whose equality rows are (nearly) dependent, e.g. a target at a domain end, and a
    problem whose centre there differs from the boundary value go one by one through
    :func:`spline_baseline_batch`, which raises the error it would raise.
    """
    out: list = [None] * len(problems)
    groups: dict[tuple, list[int]] = {}
    for i, (p, c) in enumerate(zip(problems, configs)):
        t = p.times_s
        key = (len(t), p.n_pcs, c.knots_per_gap, c.boundary, p.start_s < t[0], p.end_s > t[-1])
        groups.setdefault(key, []).append(i)
    for key, members in groups.items():
        rest = members
        if key[-2] and key[-1]:  # the breakpoints are the domain ends and every target
            rest = _spline_group(
                [problems[i] for i in members], [configs[i] for i in members], members, out
            )
        for i in rest:
            r = spline_baseline_batch([problems[i]], configs[i])[0]
            out[i] = (r.knots, r.control_points)
    return out


def _spline_group(problems, configs, members: list[int], out: list) -> list[int]:
    """Solve one group (every target strictly inside its domain) into ``out``; returns the
    members left for the per-problem path."""
    config = configs[0]
    t = np.stack([p.times_s for p in problems])  # (B, n)
    n_prob, n = t.shape
    start = np.array([p.start_s for p in problems])[:, None]
    end = np.array([p.end_s for p in problems])[:, None]
    kpg = config.knots_per_gap
    knots = bspline.knots_from_breakpoints(np.hstack((start, t, end)), kpg)
    kv = bspline.clamped_knot_vector(knots)
    b_t = bspline.basis(kv, t)  # (B, n, n_ctrl)
    d2_k = bspline.basis(kv, knots, 2)
    n_knots = knots.shape[1]
    h = (knots[:, -1] - knots[:, 0]) * (kpg + 1) / (n_knots - 1)
    gram = h[:, None, None] ** 3 * bspline.accel_gram(knots, d2_k)
    rows = [b_t]
    if config.boundary:  # S, S, S', S', S'', S'' at start, end
        rows.append(boundary_rows(knots, d2_k))
    e = np.concatenate(rows, axis=1)
    scale = np.linalg.norm(e, axis=2)
    e = e / scale[:, :, None]
    m_e = e.shape[1]
    q, r_full = np.linalg.qr(np.swapaxes(e, 1, 2), mode="complete")
    r1 = r_full[:, :m_e]
    diag = np.abs(np.diagonal(r1, axis1=1, axis2=2))
    use = diag.min(axis=1) > 1e-8 * diag.max(axis=1)
    r1 = np.where(use[:, None, None], r1, np.eye(m_e))
    particular = q[:, :, :m_e] @ np.swapaxes(np.linalg.inv(r1), 1, 2)  # E^+ (B, n_ctrl, m_e)
    null = q[:, :, m_e:]
    p = problems[0].n_pcs
    centre = np.stack([pr.centre for pr in problems])  # (B, n, p)
    rhs = [centre]
    if config.boundary:
        ends_at = np.empty((n_prob, 2, p))  # start and end values
        for b, (pr, c) in enumerate(zip(problems, configs)):
            for row, value in ((0, c.start_value), (1, c.end_value)):
                if value is None:
                    ends_at[b, row] = pr.centre[-row]
                elif np.shape(value) in ((), (p,)):
                    ends_at[b, row] = value
                else:  # the per-problem path says what is wrong with it
                    use[b] = False
                    ends_at[b, row] = 0.0
        rhs += [ends_at, np.zeros((n_prob, 4, p))]
    rhs = np.concatenate(rhs, axis=1) / scale[:, :, None]
    x0 = particular @ rhs
    use &= np.abs(e @ x0 - rhs).max(axis=(1, 2)) <= 1e-9
    if null.shape[2]:
        zg = np.swapaxes(null, 1, 2) @ gram
        x = x0 - null @ np.linalg.solve(zg @ null, zg @ x0)
    else:
        x = x0
    for b in np.flatnonzero(use).tolist():
        out[members[b]] = (kv[b], x[b])
    return [m for m, u in zip(members, use.tolist()) if not u]

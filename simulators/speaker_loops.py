"""Compiled inner loops of the task-dynamics speaker (:mod:`simulators.speaker`): the gesture
activations of every integration step, the state's step-by-step update, and the search for the
true instants in the articulation speed.

Each loop does, element by element, the same floating-point operations in the same order as
the NumPy code it replaced (no fast-math, no fused multiply-add), so the speaker's results are
the same bits; tests/simulators/test_speaker_loops.py checks it against that code on a whole
session.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def activation_rows(onset, offset, n_steps, dt, ramp_s):
    """The gesture activations of every integration step, kept only where they change.

    Step ``s`` (1-based) holds its gesture activations at its mid-point ``(s - 0.5) dt``; a
    gesture's activation is ``smoothstep((t - onset) / ramp) * smoothstep((offset - t) / ramp)``.
    Outside the ramps every activation is exactly 0 or 1, so most steps repeat the previous
    step's activations (and with them its blended target, frequency and decay). Only the steps
    within two steps of a ramp are evaluated: anywhere else every activation is saturated, on
    the same side as one step before, and the row cannot change.

    Parameters
    ----------
    onset, offset : (B, n) gesture activation windows of B executions of n visemes, s.
    n_steps : integration steps per execution.
    dt : step, s.
    ramp_s : activation ramp duration, s.

    Returns
    -------
    rows : (R, n) the activations of the steps that start a new row, execution by execution.
    starts_row : (B, n_steps) bool, True where step ``s + 1`` starts a new row (always step 1).
    first_row : (B + 1,) int64, the rows of execution ``b`` are ``first_row[b]:first_row[b + 1]``.
    """
    n_exec, n = onset.shape
    rows = np.empty((n_exec * n_steps, n))
    starts_row = np.zeros((n_exec, n_steps), np.bool_)
    first_row = np.zeros(n_exec + 1, np.int64)
    near_ramp = np.empty(n_steps, np.bool_)
    cur = np.empty(n)
    margin = 2 * dt  # far beyond any rounding of t, onset and offset
    r = 0
    for b in range(n_exec):
        first_row[b] = r
        near_ramp[:] = False
        near_ramp[0] = True
        for i in range(n):
            for lo_t, hi_t in (
                (onset[b, i] - margin, onset[b, i] + ramp_s + margin),
                (offset[b, i] - ramp_s - margin, offset[b, i] + margin),
            ):
                # step s (0-based) holds t = (s + 0.5) dt
                lo = max(int(np.floor(lo_t / dt - 0.5)) - 1, 0)
                hi = min(int(np.ceil(hi_t / dt - 0.5)) + 1, n_steps - 1)
                if lo <= hi:
                    near_ramp[lo : hi + 1] = True
        for s in range(n_steps):
            if not near_ramp[s]:
                continue
            t = ((s + 1) - 0.5) * dt
            same = s > 0
            for i in range(n):
                a = min(max((t - onset[b, i]) / ramp_s, 0.0), 1.0)
                c = min(max((offset[b, i] - t) / ramp_s, 0.0), 1.0)
                cur[i] = (a * a * (3 - 2 * a)) * (c * c * (3 - 2 * c))
                if same and cur[i] != rows[r - 1, i]:
                    same = False
            if not same:
                rows[r] = cur
                starts_row[b, s] = True
                r += 1
    first_row[n_exec] = r
    return rows[:r].copy(), starts_row, first_row


@njit(cache=True)
def integrate(u, om, decay, starts_row, first_row, dt, substeps, params):
    """The critically damped state update, exact for a target held over each step.

    Per step and articulator, with the step's row of ``u``, ``om``, ``decay``:
    ``e = x - u; k = v + om e; x = u + (e + k dt) decay; v = (v - om k dt) decay``.

    Parameters
    ----------
    u, om, decay : (R, P) blended target, frequency (rad/s) and ``exp(-om dt)`` of each row of
        :func:`activation_rows`.
    starts_row, first_row : as returned by :func:`activation_rows`.
    dt : step, s.
    substeps : steps per frame; the state after every ``substeps``-th step is a frame.
    params : (B, n_frames, P) output, frame 0 already holds the start (rest, zeros); frames
        ``1 ..`` are written.
    """
    n_exec, n_steps = starts_row.shape
    n_par = u.shape[1]
    x = np.zeros(n_par)
    v = np.zeros(n_par)
    for b in range(n_exec):
        x[:] = 0.0
        v[:] = 0.0
        r = first_row[b] - 1
        for s in range(n_steps):
            if starts_row[b, s]:
                r += 1
            for p in range(n_par):
                e = x[p] - u[r, p]
                k = v[p] + om[r, p] * e
                x[p] = u[r, p] + (e + k * dt) * decay[r, p]
                v[p] = (v[p] - om[r, p] * k * dt) * decay[r, p]
            if (s + 1) % substeps == 0:
                params[b, (s + 1) // substeps, :] = x


@njit(cache=True)
def _speed_minimum(speed, start, end, fps, visible_dip):
    """The sub-frame minimum (frames) of ``speed`` inside ``[start, end]`` s, NaN where it is on
    the part's edge or dips by less than ``visible_dip`` on either side."""
    n_frames = speed.shape[0]
    lo = max(int(np.floor(start * fps)), 1)
    hi = min(int(np.ceil(end * fps)), n_frames - 2)
    stop = hi + 1  # speed[lo : hi + 1], with Python's slice rules
    if stop < 0:
        stop += n_frames
    stop = min(max(stop, 0), n_frames)
    lo = min(lo, n_frames)
    length = stop - lo
    if length < 3:
        return np.nan
    k = 0
    for j in range(1, length):
        if speed[lo + j] < speed[lo + k]:
            k = j
    if not 0 < k < length - 1:
        return np.nan
    left = speed[lo]
    for j in range(lo + 1, lo + k + 1):
        left = max(left, speed[j])
    right = speed[lo + k]
    for j in range(lo + k + 1, stop):
        right = max(right, speed[j])
    a, m, c = speed[lo + k - 1], speed[lo + k], speed[lo + k + 1]
    if min(left, right) - m < visible_dip:
        return np.nan  # a shoulder of a movement that goes on, not a turn or a dwell
    den = a - 2 * m + c
    return (lo + k) + (0.5 * (a - c) / den if den > 0 else 0.0)


@njit(cache=True)
def instant_search(speed, start, end, tau, fps, moves, visible_dip, determinate_frames):
    """True instants, visibility and determinacy of B executions (see
    ``SyntheticSpeaker._instants`` for what they mean).

    Parameters
    ----------
    speed : (B, n_frames) articulation speed, units/s.
    start, end : (B, n) each viseme's part of its execution, s.
    tau : (B, n) scheduled instants, s (the instant of a viseme with no visible minimum).
    fps : frame rate, Hz.
    moves : (m, 2) shifts of the part's (start, end), s, under which a determinate minimum
        stays within ``determinate_frames``.
    visible_dip : speed rise, units/s, on both sides that makes a minimum visible.

    Returns
    -------
    instants : (B, n) s; visible, determinate : (B, n) bool.
    """
    n_exec, n = start.shape
    out = np.empty((n_exec, n))
    visible = np.zeros((n_exec, n), np.bool_)
    determinate = np.zeros((n_exec, n), np.bool_)
    half = 0.5 / fps
    for b in range(n_exec):
        for i in range(n):
            f = _speed_minimum(speed[b], start[b, i] + 0.0, end[b, i] + 0.0, fps, visible_dip)
            if np.isnan(f):
                out[b, i] = tau[b, i]
                continue
            out[b, i] = f / fps
            visible[b, i] = True
            det = True
            for j in range(moves.shape[0]):
                g = _speed_minimum(
                    speed[b], start[b, i] + moves[j, 0], end[b, i] + moves[j, 1], fps, visible_dip
                )
                if np.isnan(g) or not abs(g - f) <= determinate_frames:
                    det = False
                    break
            determinate[b, i] = det
        # An unseen viseme's scheduled instant may fall beyond a seen neighbour's: keep it
        # between its neighbours, half a frame clear of each (in order, as a fixed neighbour
        # bounds the next).
        for i in range(n):
            if visible[b, i]:
                continue
            lo_t = out[b, i - 1] + half if i > 0 else -np.inf
            hi_t = out[b, i + 1] - half if i + 1 < n else np.inf
            if lo_t < hi_t:
                y = out[b, i]
                if lo_t > y:
                    y = lo_t
                if hi_t < y:
                    y = hi_t
                out[b, i] = y
            else:
                out[b, i] = 0.5 * (lo_t + hi_t)
    return out, visible, determinate

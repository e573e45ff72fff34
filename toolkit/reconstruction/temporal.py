"""Temporal alignment of free-running cameras.

The two cameras are not in step (and never at exactly their nominal rate): each frame has its
own host time. Subtracting each camera's latency offset (from the LED sync check) puts both on
the metronome's clock; the second camera's 2D tracks are then resampled at the first camera's
frame times by linear interpolation, never across a gap in the data.
"""

from __future__ import annotations

import numpy as np


def resample_tracks(
    times_ns: np.ndarray, tracks: np.ndarray, at_ns: np.ndarray, max_gap_s: float
) -> np.ndarray:
    """Resample 2D tracks at other instants.

    Parameters
    ----------
    times_ns : (n,) int64 frame times of ``tracks`` (host ns, latency-corrected), increasing.
    tracks : (n, n_markers, 2) px, NaN where a marker was not seen.
    at_ns : (k,) the instants wanted (host ns).
    max_gap_s : never interpolate between samples further apart than this (s); such instants,
        and instants outside ``times_ns``, come out NaN.

    Returns
    -------
    (k, n_markers, 2) px.
    """
    times_ns = np.asarray(times_ns, np.int64)
    tracks = np.asarray(tracks, float)
    at_ns = np.asarray(at_ns, np.int64)
    n, m, _ = tracks.shape
    out = np.full((len(at_ns), m, 2), np.nan)
    if n < 2 or len(at_ns) == 0:
        return out
    t = (times_ns - times_ns[0]).astype(float) * 1e-9
    q = (at_ns - times_ns[0]).astype(float) * 1e-9
    # Bracketing samples of each query instant; equal to a sample time takes that sample.
    hi = np.clip(np.searchsorted(t, q, side="right"), 1, n - 1)
    lo = hi - 1
    inside = (q >= t[0]) & (q <= t[-1]) & (t[hi] - t[lo] <= max_gap_s)
    w = np.where(inside, (q - t[lo]) / np.maximum(t[hi] - t[lo], 1e-12), 0.0)[:, None, None]
    val = (1 - w) * tracks[lo] + w * tracks[hi]  # NaN at either end gives NaN
    out[inside] = val[inside]
    return out


def common_clock_ns(host_ns: np.ndarray, latency_ns: float | None) -> np.ndarray:
    """Host times minus the camera's latency offset (exposure on the metronome's clock)."""
    return np.asarray(host_ns, np.int64) - int(round(latency_ns or 0.0))

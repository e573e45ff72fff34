"""Cleaning 3D marker trajectories: spikes rejected, short gaps filled, optional low-pass."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import median_filter
from scipy.signal import butter, sosfiltfilt


@dataclass
class CleaningReport:
    """Counts of marker samples (frame x marker) changed by cleaning."""

    spikes_removed: int
    gap_samples_filled: int
    gap_samples_left: int  # in gaps longer than the limit: left missing and flagged
    long_gaps: int  # number of such gaps
    lowpass_hz: float | None


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) indices of the runs of True in a 1-D bool array."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def _bridge_nans(p: np.ndarray) -> np.ndarray:
    """A copy of (n_frames, n_markers, 3) with each marker's missing samples linearly bridged
    (held at the ends), for filters that need finite input."""
    out = np.array(p, float)
    t = np.arange(len(out))
    for j in range(out.shape[1]):
        good = np.isfinite(out[:, j]).all(axis=1)
        if good.any() and not good.all():
            for k in range(3):
                out[~good, j, k] = np.interp(t[~good], t[good], out[good, j, k])
    return out


def remove_spikes(
    points: np.ndarray, threshold_mm: float = 3.0, window: int = 7
) -> tuple[np.ndarray, int]:
    """NaN out samples further than ``threshold_mm`` from the running median (``window``
    frames) of their marker. ``points`` (n_frames, n_markers, 3) mm."""
    p = np.array(points, float)
    if len(p) < window:
        return p, 0
    med = median_filter(_bridge_nans(p), size=(window, 1, 1), mode="nearest")
    dev = np.linalg.norm(p - med, axis=2)
    spikes = dev > threshold_mm  # NaN deviations compare False
    p[spikes] = np.nan
    return p, int(spikes.sum())


def fill_gaps(points: np.ndarray, max_gap_frames: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Linear interpolation over gaps of at most ``max_gap_frames`` frames per marker.

    Returns the filled points (n_frames, n_markers, 3), a mask (n_frames, n_markers) of samples
    still missing, and the number of samples filled. Gaps at the ends are never filled.
    """
    p = np.array(points, float)
    n, m, _ = p.shape
    missing = ~np.isfinite(p).all(axis=2)
    filled = 0
    t = np.arange(n)
    for j in range(m):
        miss = missing[:, j]
        if not miss.any() or miss.all():
            continue
        # runs of missing samples
        starts, ends = _runs(miss)
        good = ~miss
        for s, e in zip(starts, ends):
            if s == 0 or e == n or e - s > max_gap_frames:
                continue
            for k in range(3):
                p[s:e, j, k] = np.interp(t[s:e], t[good], p[good, j, k])
            missing[s:e, j] = False
            filled += e - s
    return p, missing, filled


def lowpass(points: np.ndarray, fps: float, cutoff_hz: float, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass along time, per marker and axis; NaN runs are left NaN
    (the filter runs on each finite stretch longer than its padding)."""
    p = np.array(points, float)
    sos = butter(order, cutoff_hz, fs=fps, output="sos")
    pad = 3 * (2 * len(sos) + 1)
    ok = np.isfinite(p).all(axis=2)
    for j in range(p.shape[1]):
        for s, e in zip(*_runs(ok[:, j])):
            if e - s > pad:
                p[s:e, j] = sosfiltfilt(sos, p[s:e, j], axis=0)
    return p


def clean(
    points: np.ndarray,
    fps: float,
    max_gap_frames: int = 10,
    spike_mm: float = 3.0,
    lowpass_hz: float | None = None,
) -> tuple[np.ndarray, np.ndarray, CleaningReport]:
    """Spikes, then gaps, then the optional low-pass. Returns points, the still-missing mask
    (n_frames, n_markers) and a report."""
    p, spikes = remove_spikes(points, spike_mm)
    p, missing, filled = fill_gaps(p, max_gap_frames)
    long_gaps = 0
    for j in range(missing.shape[1]):
        long_gaps += len(_runs(missing[:, j])[0])
    if lowpass_hz:
        p = lowpass(p, fps, lowpass_hz)
    return p, missing, CleaningReport(spikes, filled, int(missing.sum()), long_gaps, lowpass_hz)

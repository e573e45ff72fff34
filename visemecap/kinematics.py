"""Smoothed position, velocity and acceleration of measured PC curves (Savitzky–Golay), and the
band-limited articulation speed that defines a viseme's instant.

Measured curves carry white noise (about 0.03 mm per PC in the simulated rig); a plain second
difference at 300 fps multiplies it by sqrt(6)·300² ≈ 2·10⁵, which drowns the acceleration
of speech (10³–10⁴ mm/s²). A local cubic fit (Savitzky–Golay) over a short window keeps the
shape of a 4–8 Hz articulation while averaging the noise away; it is linear, so it runs on a
whole stack of takes at once.

The *instant* of a viseme is a landmark of the articulation speed band-limited to
:data:`ARTICULATION_HZ` (:func:`articulation_speed`), the way kinematic landmarks are found
on low-passed articulograph signals: speech movements live below ~10 Hz (syllables at 2–7 Hz,
gestures of 100–200 ms), while the 7-D speed of the raw curve also has dips a few ms wide
where one gesture hands over to the next — sub-millimetre details whose position no
measurement can pin down (see ``docs/labelling-and-extraction.md``). The simulator's truth and
the labeller share this definition.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.signal import butter, savgol_filter, sosfiltfilt

#: Window lengths in seconds (rounded to an odd frame count) for each derivative.
SMOOTH_S = 0.030  # values at label instants
ACCEL_S = 0.080  # Type 4 acceleration ranges
POLYORDER = 3
ARTICULATION_HZ = 10.0  # band of speech articulation: viseme instants are found below it
ARTICULATION_ORDER = 4  # Butterworth order (run forwards and backwards: zero phase)


def _window(seconds: float, fps: float, n_frames: int, polyorder: int = POLYORDER) -> int:
    w = int(round(seconds * fps)) | 1  # odd
    # At low frame rates (a 60 fps rig) the window in seconds holds too few samples to average
    # any noise: keep at least twice the polynomial's degree of freedom.
    w = max(w, 2 * polyorder + 1)
    if w > n_frames:
        w = n_frames if n_frames % 2 else n_frames - 1
    return w


def smooth(
    pcs: np.ndarray,
    fps: float,
    deriv: int = 0,
    seconds: float | None = None,
    polyorder: int = POLYORDER,
) -> np.ndarray:
    """Savitzky–Golay estimate of the curve (``deriv=0``), its velocity (1, units/s) or its
    acceleration (2, units/s²).

    Parameters
    ----------
    pcs : (..., n_frames, n_pcs) curves sampled at ``fps``.
    fps : frames per second.
    deriv : 0, 1 or 2.
    seconds : window length (default: :data:`SMOOTH_S` for values and velocity, :data:`ACCEL_S`).
    polyorder : degree of the local polynomial (default cubic).

    Returns
    -------
    Array of the same shape as ``pcs``.
    """
    pcs = np.asarray(pcs, dtype=float)
    n = pcs.shape[-2]
    if seconds is None:
        seconds = (SMOOTH_S, SMOOTH_S, ACCEL_S)[deriv]
    w = _window(seconds, fps, n, polyorder)
    if w <= polyorder:
        return np.gradient(pcs, axis=-2) * fps if deriv == 1 else pcs.copy()
    # filter along a contiguous last axis (several times faster than along axis -2)
    t = np.ascontiguousarray(np.swapaxes(pcs, -1, -2))
    # edges repeat the end sample: takes begin and end at rest, and "interp" costs a Python
    # polyfit per curve
    out = savgol_filter(t, w, polyorder, deriv=deriv, delta=1.0 / fps, axis=-1, mode="nearest")
    return np.swapaxes(out, -1, -2)


def articulation_speed(
    pcs: np.ndarray, fps: float, cutoff_hz: float | None = ARTICULATION_HZ
) -> np.ndarray:
    """Speed ``|dS/dt|`` over all PCs of the curves low-passed at ``cutoff_hz`` (a zero-phase
    Butterworth of order :data:`ARTICULATION_ORDER`), units/s.

    Parameters
    ----------
    pcs : (..., n_frames, n_pcs) curves sampled at ``fps``. Missing samples (NaN or inf, a
        marker lost for a frame or two) are bridged linearly first: a recursive filter would
        otherwise spread one of them over the whole take.
    fps : frames per second.
    cutoff_hz : None (or at/above Nyquist) takes the unfiltered curve's central difference.

    Returns
    -------
    (..., n_frames) speed.
    """
    pcs = _bridge_gaps(np.asarray(pcs, dtype=float))
    n = pcs.shape[-2]
    if cutoff_hz is not None and cutoff_hz < 0.5 * fps and n > 1:
        sos = _lowpass_sos(float(cutoff_hz), float(fps)).copy()  # sosfilt wants it writable
        # takes begin and end at rest, so the default odd extension at the edges is harmless
        pcs = sosfiltfilt(sos, pcs, axis=-2, padlen=min(3 * (2 * len(sos) + 1), n - 1))
    vel = np.gradient(pcs, axis=-2) * fps if n > 1 else np.zeros_like(pcs)
    return np.sqrt(np.einsum("...np,...np->...n", vel, vel))


@lru_cache(maxsize=16)
def _lowpass_sos(cutoff_hz: float, fps: float) -> np.ndarray:
    """The articulation low-pass as second-order sections (designed once per cutoff and rate:
    the design cost as much as the filtering of a take)."""
    sos = butter(ARTICULATION_ORDER, cutoff_hz, fs=fps, output="sos")
    sos.flags.writeable = False
    return sos


def _bridge_gaps(pcs: np.ndarray) -> np.ndarray:
    """Curves (..., n, p) with non-finite samples replaced by linear interpolation along time
    (the nearest finite value beyond the ends; 0 for a curve with no finite sample)."""
    if np.isfinite(pcs).all():
        return pcs
    n = pcs.shape[-2]
    rows = np.moveaxis(pcs, -2, -1).reshape(-1, n).copy()  # (curves, n)
    x = np.arange(n)
    for i in np.flatnonzero(~np.isfinite(rows).all(axis=1)):
        miss = ~np.isfinite(rows[i])
        rows[i, miss] = np.interp(x[miss], x[~miss], rows[i, ~miss]) if (~miss).any() else 0.0
    return np.moveaxis(rows.reshape(*pcs.shape[:-2], pcs.shape[-1], n), -1, -2)

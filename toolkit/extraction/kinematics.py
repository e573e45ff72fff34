"""Smoothed position, velocity and acceleration of measured PC curves (Savitzky–Golay).

Measured curves carry white noise (about 0.03 mm per PC in the simulated rig); a plain second
difference at 300 fps multiplies it by sqrt(6)·300² ≈ 2·10⁵, which drowns the acceleration
of speech (10³–10⁴ mm/s²). A local cubic fit (Savitzky–Golay) over a short window keeps the
shape of a 4–8 Hz articulation while averaging the noise away; it is linear, so it runs on a
whole stack of takes at once.
"""
from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

#: Window lengths in seconds (rounded to an odd frame count) for each derivative.
SMOOTH_S = 0.030  # values at label instants
VELOCITY_S = 0.100  # coarse speed minima (labelling; quintic, see labelling.py)
ACCEL_S = 0.080  # Type 4 acceleration ranges
POLYORDER = 3


def _window(seconds: float, fps: float, n_frames: int, polyorder: int = POLYORDER) -> int:
    w = int(round(seconds * fps)) | 1  # odd
    # At low frame rates (a 60 fps rig) the window in seconds holds too few samples to average
    # any noise: keep at least twice the polynomial's degree of freedom.
    w = max(w, 2 * polyorder + 1)
    if w > n_frames:
        w = n_frames if n_frames % 2 else n_frames - 1
    return w


def smooth(pcs: np.ndarray, fps: float, deriv: int = 0, seconds: float | None = None,
           polyorder: int = POLYORDER) -> np.ndarray:
    """Savitzky–Golay estimate of the curve (``deriv=0``), its velocity (1, units/s) or its
    acceleration (2, units/s²).

    Parameters
    ----------
    pcs : (..., n_frames, n_pcs) curves sampled at ``fps``.
    fps : frames per second.
    deriv : 0, 1 or 2.
    seconds : window length (default: :data:`SMOOTH_S`, :data:`VELOCITY_S`, :data:`ACCEL_S`).
    polyorder : degree of the local polynomial (default cubic).

    Returns
    -------
    Array of the same shape as ``pcs``.
    """
    pcs = np.asarray(pcs, dtype=float)
    n = pcs.shape[-2]
    if seconds is None:
        seconds = (SMOOTH_S, VELOCITY_S, ACCEL_S)[deriv]
    w = _window(seconds, fps, n, polyorder)
    if w <= polyorder:
        return np.gradient(pcs, axis=-2) * fps if deriv == 1 else pcs.copy()
    # filter along a contiguous last axis (several times faster than along axis -2)
    t = np.ascontiguousarray(np.swapaxes(pcs, -1, -2))
    # edges repeat the end sample: takes begin and end at rest, and "interp" costs a Python
    # polyfit per curve
    out = savgol_filter(t, w, polyorder, deriv=deriv, delta=1.0 / fps, axis=-1, mode="nearest")
    return np.swapaxes(out, -1, -2)

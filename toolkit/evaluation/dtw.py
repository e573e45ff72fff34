"""The DTW distance of the evaluation: dtaidistance's banded DTW, compiled for many curves at once.

The distance is dtaidistance's ``dtw.distance`` with a ``window`` (Sakoe–Chiba band: cells with
|i − j| < window) and its defaults otherwise: the squared difference of two samples as the cost,
the recurrence ``D[i, j] = cost + min(D[i−1, j−1], D[i−1, j], D[i, j−1])``, and the square root
of the last cell. The same additions in the same order as dtaidistance's C code, so the same
numbers (a test runs dtaidistance on the evaluation's curves); what differs is that one call
walks every column of a take together (the innermost loop runs over the columns, which the
compiler vectorises), instead of one call into dtaidistance per curve (~0.13 ms each, most of it
the call).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _banded_dtw(s: np.ndarray, r: np.ndarray, band: int) -> np.ndarray:  # pragma: no cover
    # compiled; rows i of s against rows j of r, |i - j| <= band, every column at once
    n, m = s.shape
    prev = np.full((n + 1, m), np.inf)
    cur = np.full((n + 1, m), np.inf)
    prev[0, :] = 0.0
    for i in range(n):
        j0 = max(0, i - band)
        j1 = min(n, i + band + 1)
        cur[j0, :] = np.inf  # the cell left of the band
        si = s[i]
        for j in range(j0, j1):
            diag, up, left, out, rj = prev[j], prev[j + 1], cur[j], cur[j + 1], r[j]
            for k in range(m):
                d = si[k] - rj[k]
                out[k] = d * d + min(diag[k], up[k], left[k])
        if j1 < n:
            cur[j1 + 1, :] = np.inf  # the cell right of the band, read by the next row
        prev, cur = cur, prev
    return np.sqrt(prev[n, :])


def dtw_distances(synthetic: np.ndarray, recorded: np.ndarray, window: int) -> np.ndarray:
    """DTW distance of every column of ``synthetic`` to the same column of ``recorded``.

    Parameters
    ----------
    synthetic, recorded : (n, m) curves sampled at the same n instants.
    window : dtaidistance's ``window``, frames: cells with |i − j| < window (at least 1: the
        diagonal alone, which gives the Euclidean distance).

    Returns
    -------
    (m,) distances: √ of the summed squared differences along the best warping path in the band.
    """
    s = np.ascontiguousarray(synthetic, dtype=float)
    r = np.ascontiguousarray(recorded, dtype=float)
    if s.ndim != 2 or s.shape != r.shape:
        raise ValueError(f"curves of equal shapes (n, m) needed, got {s.shape} and {r.shape}")
    if s.shape[0] == 0:
        return np.full(s.shape[1], np.nan)
    return _banded_dtw(s, r, max(int(window), 1) - 1)

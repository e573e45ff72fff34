"""The studentized range distribution for Tukey's HSD, vectorised over every pair at once.

``scipy.stats.studentized_range`` integrates the double integral of its CDF with adaptive
``nquad`` for each value separately (tens of ms each; 120 pairs of 16 experiments took seconds).
Here the same integral is evaluated with fixed Gauss–Legendre rules for all values together::

    F(q; k, df) = ∫_0^∞ g_df(s) P_k(q s) ds,     P_k(w) = k ∫ φ(z) (Φ(z) − Φ(z − w))^(k−1) dz

(Lund & Lund 1983; ``g_df`` the density of chi_df / sqrt(df), ``P_k`` the CDF of the range of k
standard normals). The inner rule covers |z| <= Z_HALF_WIDTH, where φ is below 1e-15; the outer
one covers s between the 1e-15 and 1 − 1e-15 quantiles of chi_df / sqrt(df). Against SciPy the
survival function agrees within 1e-11 (SciPy's own tolerances are 1e-11 absolute, 1e-12
relative) for k from 2 to 16 and df from 2 to 20,000 (tests/toolkit/test_stats.py). For
df >= ASYMPTOTIC_DF SciPy, and this module, use the limit df = ∞ (s = 1).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import optimize, special
from scipy import stats as sps

Z_HALF_WIDTH = 8.5
Z_NODES, S_NODES = 128, 96
TAIL = 1e-15
ASYMPTOTIC_DF = 100_000  # SciPy's switch to the df = ∞ integral


def _legendre(n: int, a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (b - a) * x + 0.5 * (a + b), 0.5 * (b - a) * w


@lru_cache(maxsize=1)
def _z_rule() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nodes z (Z,), Φ(z) and the weights φ(z) dz of the inner integral."""
    z, w = _legendre(Z_NODES, -Z_HALF_WIDTH, Z_HALF_WIDTH)
    return z, special.ndtr(z), w * np.exp(-0.5 * z * z) / np.sqrt(2.0 * np.pi)


@lru_cache(maxsize=64)
def _s_rule(df: float) -> tuple[np.ndarray, np.ndarray]:
    """Nodes s (S,) and weights g_df(s) ds of the outer integral."""
    if df >= ASYMPTOTIC_DF:
        return np.ones(1), np.ones(1)
    lo = np.sqrt(sps.chi2.ppf(TAIL, df) / df)
    hi = np.sqrt(sps.chi2.isf(TAIL, df) / df)
    s, w = _legendre(S_NODES, lo, hi)
    return s, w * sps.chi.pdf(s * np.sqrt(df), df) * np.sqrt(df)


def cdf(q, k: int, df: float) -> np.ndarray:
    """P(Q <= q) of the studentized range of ``k`` means with ``df`` degrees of freedom.

    Parameters
    ----------
    q : array of values >= 0 (any shape); k : number of groups (>= 2); df : error degrees of
    freedom (> 0), one value for all ``q``.

    Returns
    -------
    Array of the shape of ``q``, clipped to [0, 1] (as SciPy does).
    """
    q = np.asarray(q, float)
    z, big_phi, wz = _z_rule()
    s, ws = _s_rule(float(df))
    w = q.reshape(-1, 1, 1) * s[None, :, None]  # (Q, S, 1) range at each outer node
    inside = big_phi - special.ndtr(z - w)  # (Q, S, Z) P(z - w < X <= z)
    p_range = k * (inside ** (k - 1) @ wz)  # (Q, S)
    return np.clip(p_range @ ws, 0.0, 1.0).reshape(q.shape)


def sf(q, k: int, df: float) -> np.ndarray:
    """P(Q > q): the p-value of a studentized range ``q`` (see :func:`cdf`)."""
    return 1.0 - cdf(q, k, df)


def ppf(p: float, k: int, df: float) -> float:
    """The ``p`` quantile (0 < p < 1) of the studentized range: the q with cdf(q) = p."""
    hi = 1.0
    while cdf(hi, k, df) < p:
        hi *= 2.0
    return float(optimize.brentq(lambda q: float(cdf(q, k, df)) - p, 0.0, hi, xtol=1e-14))

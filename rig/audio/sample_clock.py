"""The audio stream's sample clock mapped onto the host clock.

A sound card's sample rate is off its nominal value by tens of ppm (0.1 ms over 2.5 s at
40 ppm) and each block's host time stamp carries scheduling noise, so the map is a straight
line fitted to every block stamp of one stream segment: ``host_ns = a + b * stream_sample``,
refitted without stamps further than 5 robust deviations from it (a late callback).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SampleClock:
    """``host_ns = origin_ns + ns_per_sample * (stream_sample - sample0)``.

    Attributes
    ----------
    sample0 : the first stamped sample (keeps the fit well conditioned).
    origin_ns : host time of ``sample0``, ns.
    ns_per_sample : ns per sample on the host clock (1e9 / the card's true rate).
    spread_ns : robust spread of the stamps around the line, ns.
    n_stamps : stamps used.
    """

    sample0: int
    origin_ns: float
    ns_per_sample: float
    spread_ns: float
    n_stamps: int

    @property
    def rate_hz(self) -> float:
        """The card's sample rate on the host clock, Hz."""
        return 1e9 / self.ns_per_sample

    def ppm(self, nominal_hz: float) -> float:
        """The rate error against the nominal rate, ppm."""
        return (self.rate_hz / nominal_hz - 1.0) * 1e6

    def host_ns(self, stream_sample) -> np.ndarray:
        """Host ns of stream samples (float; fractional samples allowed)."""
        s = np.asarray(stream_sample, dtype=np.float64)
        return self.origin_ns + self.ns_per_sample * (s - self.sample0)

    def stream_sample(self, host_ns) -> np.ndarray:
        """Stream sample (float) at host times, ns."""
        h = np.asarray(host_ns, dtype=np.float64)
        return self.sample0 + (h - self.origin_ns) / self.ns_per_sample


def fit_sample_clock(
    stream_sample: np.ndarray, host_ns: np.ndarray, nominal_hz: float
) -> SampleClock | None:
    """Fit the map from block stamps ``stream_sample`` (n,) and ``host_ns`` (n,) int64.

    Returns None with fewer than two stamps. With stamps spanning less than 0.5 s the rate is
    taken as nominal (too short to see a rate error) and only the offset is fitted.
    """
    s = np.asarray(stream_sample, dtype=np.int64)
    h = np.asarray(host_ns, dtype=np.int64)
    if len(s) < 2:
        return None
    s0, h0 = int(s[0]), int(h[0])
    x = (s - s0).astype(np.float64)
    y = (h - h0).astype(np.float64)
    keep = np.ones(len(x), bool)
    slope = 1e9 / nominal_hz
    for _ in range(3):
        if x[keep].max() - x[keep].min() >= 0.5 * nominal_hz:
            slope, icpt = np.polyfit(x[keep], y[keep], 1)
        else:
            icpt = float(np.median(y[keep] - slope * x[keep]))
        r = y - (icpt + slope * x)
        mad = 1.4826 * float(np.median(np.abs(r[keep])))
        new = np.abs(r) <= max(5 * mad, 1.0)
        if new.sum() < 2 or np.array_equal(new, keep):
            break
        keep = new
    return SampleClock(s0, h0 + float(icpt), float(slope), mad, int(keep.sum()))

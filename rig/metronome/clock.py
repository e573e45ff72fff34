"""Device -> host clock map from ``TIME`` round trips.

Each round trip gives ``(host_send_ns, host_recv_ns, device_us_unwrapped)``: the device read
its counter at some host instant between send and receive. On a real serial line that window
is narrower by the time the bytes take on the wire (10 bits per byte at the baud rate): the
device reads its counter only after the command's last byte arrived, and the reply's last byte
arrives at least its wire time after the reading. :class:`SyncSample` carries both wire times
and the fits use the narrowed bounds ``lo_ns .. hi_ns``. The map is a line
``host_ns = offset_ns + slope * 1000 * (device_us_unwrapped - ref_us)`` refitted on every new
sample over the last ``window`` round trips. Two estimators:

``"lsq"``
    Least squares through the *midpoints* of the ``keep`` fastest round trips (one pass of
    3-sigma outlier rejection). A midpoint is off by half the difference of the two one-way
    latencies, so with 0.1-5 ms of jitter each way its error is up to ~2 ms per sample.
``"band"`` (default)
    Every round trip is a hard bound: the true line passes *between* ``(x, lo)`` and
    ``(x, hi)``. The lines that do form a convex set, computed exactly from the upper hull
    of the lower bounds and the lower hull of the upper bounds: feasible slopes
    ``b_min .. b_max`` (within ±``max_ppm``) and, per slope, the offsets
    ``max(lo - b x) .. min(hi - b x)``. The fit line is the centre slope and the centre of
    its band; a device time maps to the middle of what the set allows there, and half that
    range is the worst-case error, :meth:`ClockFit.bound_ns` (it grows away from the
    samples as the slope's uncertainty adds up). Only the *fastest* direction of each round
    trip matters, so the error shrinks with the minimum one-way latency rather than with
    their spread. ``benchmarks/metronome_sync.py`` compares both estimators on one run.

:class:`ClockMap` is *locked* when that bound, from the newest reading to ``lock_horizon_s``
beyond it (a take), is at most ``lock_bound_ns``.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class SyncSample:
    """One TIME round trip: host send/receive instants (monotonic ns) and the device reading."""

    host_send_ns: int
    host_recv_ns: int
    device_us: int
    device_us_unwrapped: int
    wire_out_ns: int = 0  # the command's bytes on the wire (host -> device)
    wire_in_ns: int = 0  # the reply's bytes on the wire (device -> host)

    @property
    def rtt_ns(self) -> int:
        return self.host_recv_ns - self.host_send_ns

    @property
    def lo_ns(self) -> int:
        """Earliest host instant the device can have read its counter."""
        return self.host_send_ns + self.wire_out_ns

    @property
    def hi_ns(self) -> int:
        """Latest host instant the device can have read its counter."""
        return max(self.host_recv_ns - self.wire_in_ns, self.lo_ns)


@dataclass(frozen=True)
class ClockFit:
    """``host_ns = offset_ns + slope * 1000 * (device_us_unwrapped - ref_us)``.

    ``drift_ppm`` is how fast the device runs against the host (positive: the device clock
    is fast). ``spread_ns``: for a ``band`` fit half the band's width at the chosen slope, for
    ``lsq`` the RMS residual of the fitted midpoints; ``n_used`` how many samples entered.
    ``feasible`` (``band`` fits only): the lines every round trip allows, as slopes ``b``
    (shape (k,)) with their offset ranges ``low .. high`` (ns, relative to ``y0``), from which
    :meth:`bound_ns` takes the worst error of the chosen line.
    """

    ref_us: int
    offset_ns: float
    slope: float
    spread_ns: float
    n_used: int
    feasible: tuple[np.ndarray, np.ndarray, np.ndarray, int] | None = field(
        default=None, repr=False, compare=False
    )

    @property
    def drift_ppm(self) -> float:
        return (1.0 / self.slope - 1.0) * 1e6

    def _range(self, device_us_unwrapped):
        """Lowest and highest host ns (relative to ``y0``) any allowed line gives."""
        b, low, high, y0 = self.feasible
        x = (np.asarray(device_us_unwrapped, dtype=np.float64) - self.ref_us)[..., None] * 1e3
        return (low + b * x).min(axis=-1), (high + b * x).max(axis=-1), y0

    def to_host_ns(self, device_us_unwrapped) -> np.ndarray | int:
        """Map unwrapped device µs (scalar or array) to host monotonic ns (int64): the line,
        or for a ``band`` fit the middle of what the round trips allow at that device time
        (the line's nearest neighbour that minimises the worst-case error)."""
        if self.feasible is not None:
            bottom, top, y0 = self._range(device_us_unwrapped)
            host = np.int64(y0) + np.rint(0.5 * (bottom + top)).astype(np.int64)
        else:
            d = np.asarray(device_us_unwrapped, dtype=np.int64) - self.ref_us
            host = np.rint(self.offset_ns + self.slope * 1000.0 * d.astype(np.float64))
            host = host.astype(np.int64)
        return int(host) if np.ndim(host) == 0 else host

    def bound_ns(self, device_us_unwrapped) -> np.ndarray | float:
        """Worst-case |mapped - true| (ns) at unwrapped device µs (scalar or array): half the
        range of host instants the round trips allow there. It holds as long as every round
        trip's bounds do (the right wire time, no stale reply) and the drift is within the
        fit's ``max_ppm``; ``inf`` for a fit without bounds (``lsq``, or a band that had to
        fall back to it)."""
        if self.feasible is None:
            out = np.full(np.shape(device_us_unwrapped), np.inf)
        else:
            bottom, top, _ = self._range(device_us_unwrapped)
            out = 0.5 * (top - bottom)
        return float(out) if np.ndim(out) == 0 else out

    def offset_at_ns(self, host_ns: int) -> float:
        """Host minus device clock (ns) at a host instant, device µs counted from 0."""
        device_us = self.ref_us + (host_ns - self.offset_ns) / (self.slope * 1000.0)
        return host_ns - device_us * 1000.0


def fit_clock(
    host_send_ns,
    host_recv_ns,
    device_us_unwrapped,
    keep: int = 30,
) -> ClockFit | None:
    """Fit the clock line through the midpoints of the fastest round trips.

    Parameters
    ----------
    host_send_ns, host_recv_ns, device_us_unwrapped : array_like, shape (n,)
        Round-trip samples: earliest and latest host monotonic ns of each reading (send and
        receive, or :attr:`SyncSample.lo_ns` / ``hi_ns``), device µs unwrapped.
    keep : int
        How many of the fastest round trips to fit (at least 3 are needed).

    Returns
    -------
    ClockFit or None
        None with fewer than 3 samples or no spread in device time.
    """
    send = np.asarray(host_send_ns, dtype=np.int64)
    recv = np.asarray(host_recv_ns, dtype=np.int64)
    dev = np.asarray(device_us_unwrapped, dtype=np.int64)
    if len(dev) < 3:
        return None
    order = np.argsort(recv - send, kind="stable")[: max(3, keep)]
    ref = int(dev[order].min())
    x = (dev[order] - ref).astype(np.float64) * 1000.0  # device ns since ref
    mid = send[order] // 2 + recv[order] // 2
    y0 = int(mid.min())
    y = (mid - y0).astype(np.float64)
    if np.ptp(x) <= 0:
        return None
    mask = np.ones(len(x), dtype=bool)
    for _ in range(2):
        slope, intercept = np.polyfit(x[mask], y[mask], 1)
        resid = y - (intercept + slope * x)
        sigma = float(np.sqrt(np.mean(resid[mask] ** 2)))
        new_mask = np.abs(resid) <= max(3.0 * sigma, 50_000.0)
        if new_mask.sum() < 3 or np.array_equal(new_mask, mask):
            break
        mask = new_mask
    return ClockFit(
        ref_us=ref,
        offset_ns=y0 + float(intercept),
        slope=float(slope),
        spread_ns=sigma,
        n_used=int(mask.sum()),
    )


def _hull(x: np.ndarray, y: np.ndarray, upper: bool) -> np.ndarray:
    """Indices of the upper (or lower) convex hull of points sorted by ``x`` (monotone
    chain): the only lower bounds (upper hull) or upper bounds (lower hull) a line that
    passes above (below) every point can touch."""
    sign = 1.0 if upper else -1.0
    x, y = x.tolist(), y.tolist()  # Python floats: this loop runs on every TIME sample
    hull: list[int] = []
    for i in range(len(x)):
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            cross = (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a])
            if sign * cross >= 0:  # b lies on the wrong side of a-i: not on the hull
                hull.pop()
            else:
                break
        hull.append(i)
    return np.asarray(hull, dtype=np.intp)


def _band_polygon(x, lo, hi, max_ppm: float):
    """The lines ``y = a + b x`` with ``lo <= y <= hi`` at every sample, as the extreme
    slopes and the offset ranges there. Returns None when no line fits, else
    ``(b_min, b_max, candidates, low(candidates), high(candidates))``: the candidate slopes
    (ends and the hulls' edge slopes inside) are where the extremes over the set sit."""
    order = np.argsort(x, kind="stable")
    x, lo, hi = x[order], lo[order], hi[order]
    li = _hull(x, lo, upper=True)
    hj = _hull(x, hi, upper=False)
    xl, yl, xh, yh = x[li], lo[li], x[hj], hi[hj]
    # every pair (lower point i, upper point j) needs lo_i - hi_j <= b (x_i - x_j)
    d = xl[:, None] - xh[None, :]
    num = yl[:, None] - yh[None, :]
    if np.any(num[d == 0] > 0):
        return None
    with np.errstate(divide="ignore", invalid="ignore"):
        r = num / d
    b_min = max(1.0 - max_ppm * 1e-6, float(r[d > 0].max(initial=-np.inf)))
    b_max = min(1.0 + max_ppm * 1e-6, float(r[d < 0].min(initial=np.inf)))
    if b_min > b_max:
        return None
    edges = np.concatenate([np.diff(yl) / np.diff(xl), np.diff(yh) / np.diff(xh)])
    edges = edges[np.isfinite(edges) & (edges > b_min) & (edges < b_max)]
    cand = np.concatenate([[b_min, b_max], edges])
    low = (yl[None, :] - cand[:, None] * xl[None, :]).max(axis=1)
    high = (yh[None, :] - cand[:, None] * xh[None, :]).min(axis=1)
    return b_min, b_max, cand, low, high, (xl, yl, xh, yh)


def fit_band(
    host_send_ns,
    host_recv_ns,
    device_us_unwrapped,
    max_ppm: float = 12_000.0,
) -> ClockFit | None:
    """Fit the clock line as the centre of the band every round trip bounds.

    The lines that pass between every round trip's bounds form a convex set. Only the upper
    convex hull of the lower bounds and the lower hull of the upper bounds constrain it, so
    it is computed exactly from a few points: the feasible slopes ``b_min .. b_max``, and
    for each slope the offsets ``low(b) .. high(b)``. The fit takes the centre slope and the
    centre of its band; :meth:`ClockFit.to_host_ns` maps each device time to the middle of
    what the set allows there, so :meth:`ClockFit.bound_ns` (half that range) is its
    worst-case error.

    Parameters
    ----------
    host_send_ns, host_recv_ns, device_us_unwrapped : array_like, shape (n,)
        Round-trip samples: earliest and latest host monotonic ns of each reading (send and
        receive, or :attr:`SyncSample.lo_ns` / ``hi_ns``), device µs unwrapped.
    max_ppm : float
        Largest device clock error allowed (a ceramic resonator can be off by 0.5 %; the
        default covers ±1.2 %). While the samples span too little time to pin the slope,
        the bound assumes this much.

    Returns
    -------
    ClockFit or None
        None with fewer than 3 samples. ``spread_ns`` is half the band's width at the chosen
        slope. When a sample contradicts the others (a stale reply) the set is empty; the
        sample the least-squares line violates most is then dropped, up to ten times, before
        falling back to :func:`fit_clock` (which has no bound).
    """
    send = np.asarray(host_send_ns, dtype=np.int64)
    recv = np.asarray(host_recv_ns, dtype=np.int64)
    dev = np.asarray(device_us_unwrapped, dtype=np.int64)
    if len(dev) < 3:
        return None
    ref = int(dev.min())
    y0 = int(send.min())
    x = (dev - ref).astype(np.float64) * 1000.0
    lo = (send - y0).astype(np.float64)
    hi = (recv - y0).astype(np.float64)
    keep = np.ones(len(x), dtype=bool)
    for _ in range(11):
        poly = _band_polygon(x[keep], lo[keep], hi[keep], max_ppm)
        if poly is not None:
            b_min, b_max, cand, low, high, hulls = poly
            center = 0.5 * (b_min + b_max)
            xl, yl, xh, yh = hulls
            low_c = float((yl - center * xl).max())
            high_c = float((yh - center * xh).min())
            return ClockFit(
                ref_us=ref,
                offset_ns=y0 + 0.5 * (low_c + high_c),
                slope=float(center),
                spread_ns=0.5 * (high_c - low_c),
                n_used=int(keep.sum()),
                feasible=(cand, low, high, y0),
            )
        # Empty set: drop the sample whose bound is violated most by the midpoint line.
        ls_fit = fit_clock(send[keep], recv[keep], dev[keep])
        if ls_fit is None or keep.sum() <= 3:
            break
        pred = ls_fit.to_host_ns(dev).astype(np.float64) - y0
        violation = np.maximum(lo - pred, pred - hi)
        violation[~keep] = -np.inf
        keep[int(np.argmax(violation))] = False
    return fit_clock(send[keep], recv[keep], dev[keep])


class ClockMap:
    """Thread-safe running clock map over the last ``window`` round trips.

    Locked means it: the map is :attr:`locked` when :meth:`bound_ns` over ``lock_horizon_s``
    (the band's worst case at the newest reading plus what the slope's uncertainty adds over
    that much further device time, e.g. one take) is at most ``lock_bound_ns``.

    Parameters
    ----------
    window : int
        Most round trips remembered.
    window_s : float
        Round trips older than this (host s before the newest) are forgotten: the set of
        lines they allow only shrinks while they stay, so a sliding window of a count would
        let the bound grow again as the fast round trips of the start leave it.
    keep : int
        Fastest round trips fitted (``lsq``).
    min_samples : int
        Samples needed before :attr:`locked` can be true.
    lock_bound_ns : float
        Error bound (ns) at or below which the map counts as locked.
    lock_horizon_s : float
        How far past the newest reading the bound must hold (s of device time).
    method : "band" or "lsq"
        The estimator (see the module docstring); ``lsq`` has no bound and never locks.
    """

    def __init__(
        self,
        window: int = 2000,
        window_s: float = 120.0,
        keep: int = 30,
        min_samples: int = 8,
        lock_bound_ns: float = 500_000.0,  # the rig's metronome.lock_bound_ms default
        lock_horizon_s: float = 3.0,  # ~ the longest default take at 200 spm
        method: str = "band",
    ):
        if method not in ("band", "lsq"):
            raise ValueError(f"clock method must be 'band' or 'lsq', got {method!r}")
        self.method = method
        self.window, self.keep, self.min_samples = window, keep, min_samples
        self.window_s = window_s
        self.lock_bound_ns, self.lock_horizon_s = lock_bound_ns, lock_horizon_s
        self._samples: deque[SyncSample] = deque(maxlen=window)
        self._fit: ClockFit | None = None
        self._last_us = 0
        self._lock = threading.Lock()

    def add(self, sample: SyncSample) -> ClockFit | None:
        """Add a round trip and refit; returns the new fit."""
        with self._lock:
            self._samples.append(sample)
            s = self._samples
            oldest = sample.host_recv_ns - int(self.window_s * 1e9)
            while s[0].host_recv_ns < oldest:
                s.popleft()
            send = [x.lo_ns for x in s]
            recv = [x.hi_ns for x in s]
            dev = [x.device_us_unwrapped for x in s]
            self._fit = (
                fit_band(send, recv, dev)
                if self.method == "band"
                else fit_clock(send, recv, dev, keep=self.keep)
            )
            self._last_us = max(dev)
            return self._fit

    def reset(self) -> None:
        """Forget every sample (the device reset or was replaced)."""
        with self._lock:
            self._samples.clear()
            self._fit = None

    @property
    def fit(self) -> ClockFit | None:
        return self._fit

    @property
    def n_samples(self) -> int:
        return len(self._samples)

    def bound_ns(self, horizon_s: float | None = None) -> float:
        """Worst-case mapping error (ns) of the current fit anywhere from the newest reading
        to ``horizon_s`` (default ``lock_horizon_s``) of device time later; inf without a fit.
        The bound is convex in device time, so the two ends are the worst."""
        fit = self._fit
        if fit is None:
            return float("inf")
        h_us = 1e6 * (self.lock_horizon_s if horizon_s is None else horizon_s)
        return float(np.max(fit.bound_ns(np.array([self._last_us, self._last_us + h_us]))))

    @property
    def locked(self) -> bool:
        return len(self._samples) >= self.min_samples and self.bound_ns() <= self.lock_bound_ns

    def to_host_ns(self, device_us_unwrapped: int) -> int:
        """Map a device instant with the current fit; -1 while there is no fit."""
        fit = self._fit
        return -1 if fit is None else fit.to_host_ns(device_us_unwrapped)

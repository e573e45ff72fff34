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
    Every round trip is a hard bound: the true line passes *between* ``(x, send)`` and
    ``(x, recv)``. For each slope the feasible offsets form the band
    ``max(send - b x) .. min(recv - b x)``; we take the centre of the slopes whose band is
    not empty, and the centre of that band. Only the *fastest* direction of each round trip
    matters, so the error shrinks with the minimum one-way latency rather than with their
    spread. This is the "keep the fastest" idea taken to its limit; ``benchmarks/metronome_sync.py`` compares both
    on the same run.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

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
    is fast). ``spread_ns`` is the RMS residual of the fitted midpoints, ``n_used`` how many
    samples entered the fit.
    """

    ref_us: int
    offset_ns: float
    slope: float
    spread_ns: float
    n_used: int

    @property
    def drift_ppm(self) -> float:
        return (1.0 / self.slope - 1.0) * 1e6

    def to_host_ns(self, device_us_unwrapped) -> np.ndarray | int:
        """Map unwrapped device µs (scalar or array) to host monotonic ns (int64)."""
        d = np.asarray(device_us_unwrapped, dtype=np.int64) - self.ref_us
        host = np.rint(self.offset_ns + self.slope * 1000.0 * d.astype(np.float64)).astype(np.int64)
        return int(host) if host.ndim == 0 else host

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


def fit_band(
    host_send_ns,
    host_recv_ns,
    device_us_unwrapped,
    max_ppm: float = 3000.0,
) -> ClockFit | None:
    """Fit the clock line as the centre of the band every round trip bounds.

    Parameters
    ----------
    host_send_ns, host_recv_ns, device_us_unwrapped : array_like, shape (n,)
        Round-trip samples: earliest and latest host monotonic ns of each reading (send and
        receive, or :attr:`SyncSample.lo_ns` / ``hi_ns``), device µs unwrapped.
    max_ppm : float
        Largest device clock error searched (ceramic resonators reach ~2000 ppm).

    Returns
    -------
    ClockFit or None
        None with fewer than 3 samples. ``spread_ns`` is half the band's width at the chosen
        slope (the worst-case offset error if the bounds are right). When a sample contradicts
        the others (a stale reply) the band is empty; the most contradicting sample is then
        dropped, up to ten times, before falling back to :func:`fit_clock`.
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
        xs, ls, hs = x[keep], lo[keep], hi[keep]
        center, half = 1.0, max_ppm * 1e-6
        for _ in range(4):  # coarse-to-fine search of the concave band width W(b)
            b = center + np.linspace(-half, half, 81)
            low = (ls[None, :] - b[:, None] * xs[None, :]).max(axis=1)
            high = (hs[None, :] - b[:, None] * xs[None, :]).min(axis=1)
            width = high - low
            # Centre of the feasible slopes: with a short span they spread wide around the
            # truth, with a long one they pin it down.
            near = np.flatnonzero(width >= min(0.0, width.max() - 1.0))
            center = 0.5 * (b[near[0]] + b[near[-1]])
            half = max(2.0 * (b[1] - b[0]), 0.5 * (b[near[-1]] - b[near[0]]))
        low_c = float((ls - center * xs).max())
        high_c = float((hs - center * xs).min())
        if high_c >= low_c:
            return ClockFit(
                ref_us=ref,
                offset_ns=y0 + 0.5 * (low_c + high_c),
                slope=float(center),
                spread_ns=0.5 * (high_c - low_c),
                n_used=int(keep.sum()),
            )
        # Empty band: drop the sample whose bound is violated most by the midpoint line.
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

    Parameters
    ----------
    window : int
        Round trips remembered (the fit uses the ``keep`` fastest of them).
    keep : int
        Fastest round trips fitted.
    min_samples : int
        Samples needed before :attr:`locked` can be true.
    lock_spread_ns : float
        Residual spread below which the map counts as locked.
    method : "band" or "lsq"
        The estimator (see the module docstring).
    """

    def __init__(
        self,
        window: int = 200,
        keep: int = 30,
        min_samples: int = 8,
        lock_spread_ns: float = 1_000_000.0,
        method: str = "band",
    ):
        if method not in ("band", "lsq"):
            raise ValueError(f"clock method must be 'band' or 'lsq', got {method!r}")
        self.method = method
        self.window, self.keep, self.min_samples = window, keep, min_samples
        self.lock_spread_ns = lock_spread_ns
        self._samples: deque[SyncSample] = deque(maxlen=window)
        self._fit: ClockFit | None = None
        self._lock = threading.Lock()

    def add(self, sample: SyncSample) -> ClockFit | None:
        """Add a round trip and refit; returns the new fit."""
        with self._lock:
            self._samples.append(sample)
            s = self._samples
            send = [x.lo_ns for x in s]
            recv = [x.hi_ns for x in s]
            dev = [x.device_us_unwrapped for x in s]
            self._fit = (
                fit_band(send, recv, dev)
                if self.method == "band"
                else fit_clock(send, recv, dev, keep=self.keep)
            )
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

    @property
    def locked(self) -> bool:
        fit = self._fit
        return (
            fit is not None
            and len(self._samples) >= self.min_samples
            and fit.spread_ns <= self.lock_spread_ns
        )

    def to_host_ns(self, device_us_unwrapped: int) -> int:
        """Map a device instant with the current fit; -1 while there is no fit."""
        fit = self._fit
        return -1 if fit is None else fit.to_host_ns(device_us_unwrapped)

"""Camera latency from the metronome LED: each camera's flash onsets against the beat times.

``latency_ns`` is the median of (LED onset in the camera's frame timestamps) minus (beat host
time): how late the camera's timestamps are. Subtract it from a camera's ``host_ns`` to put
its frames on the beat clock; the spread says how far to trust that.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from visemecap.rig.tracking.led import flash_onsets


@dataclass
class SyncResult:
    """One camera's LED sync check.

    Attributes
    ----------
    camera : str
    latency_ns : int
        Median onset-minus-beat time (ns); 0 when nothing matched.
    spread_ns : int
        Robust spread of the differences: 1.4826 x median absolute deviation (ns).
    n_beats, n_onsets, n_matched : int
        Beats in the window, LED onsets found, onsets matched to a beat.
    residuals_ns : (n_matched,) int64
        Onset minus beat minus latency per matched beat.
    """

    camera: str
    latency_ns: int
    spread_ns: int
    n_beats: int
    n_onsets: int
    n_matched: int
    residuals_ns: np.ndarray

    @property
    def ok(self) -> bool:
        return self.n_matched >= max(3, self.n_beats // 2)

    def describe(self) -> str:
        return (
            f"{self.camera}: latency {self.latency_ns / 1e6:+.3f} ms, spread "
            f"{self.spread_ns / 1e6:.3f} ms, {self.n_matched}/{self.n_beats} beats matched"
        )


def match_onsets(onset_ns, beat_ns, max_offset_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Pair each onset with the nearest beat within ``max_offset_ns`` (one onset per beat).

    Returns index arrays ``(onset_idx, beat_idx)``.
    """
    onset = np.asarray(onset_ns, dtype=np.int64)
    beats = np.sort(np.asarray(beat_ns, dtype=np.int64))
    if len(onset) == 0 or len(beats) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    j = np.searchsorted(beats, onset)
    left, right = np.clip(j - 1, 0, len(beats) - 1), np.clip(j, 0, len(beats) - 1)
    j = np.where(np.abs(onset - beats[left]) <= np.abs(onset - beats[right]), left, right)
    d = np.abs(onset - beats[j])
    ok = d <= max_offset_ns
    oi, bj, d = np.nonzero(ok)[0], j[ok], d[ok]
    # keep the closest onset when two claim one beat
    order = np.lexsort((d, bj))
    _, first = np.unique(bj[order], return_index=True)
    keep = order[first]
    return oi[keep], bj[keep]


def sync_offset(
    camera: str,
    host_ns,
    led_brightness,
    beat_host_ns,
    *,
    exposure_s: float | None = None,
    max_offset_s: float = 0.05,
) -> SyncResult:
    """Latency offset and spread of one camera.

    Parameters
    ----------
    host_ns : (n,) int64
        The camera's frame times.
    led_brightness : (n,) float
        LED brightness per frame.
    beat_host_ns : (k,) int64
        Metronome beat times mapped to host ns (only beats inside the frames' span count).
    exposure_s : float, optional
        The camera's exposure time (timestamps at mid-exposure): sharper onsets, see
        :func:`rig.tracking.led.flash_onsets`.
    max_offset_s : float
        Largest plausible |latency|; onsets further from every beat are not matched.
    """
    host_ns = np.asarray(host_ns, dtype=np.int64)
    beats = np.asarray(beat_host_ns, dtype=np.int64)
    if len(host_ns):
        beats = beats[(beats >= host_ns[0]) & (beats <= host_ns[-1])]
    onsets = flash_onsets(host_ns, led_brightness, exposure_s=exposure_s).onset_ns
    oi, bj = match_onsets(onsets, beats, int(max_offset_s * 1e9))
    diff = onsets[oi] - beats[bj]
    if len(diff) == 0:
        return SyncResult(camera, 0, 0, len(beats), len(onsets), 0, np.zeros(0, np.int64))
    lat = int(np.median(diff))
    spread = int(round(1.4826 * np.median(np.abs(diff - lat))))
    return SyncResult(camera, lat, spread, len(beats), len(onsets), len(diff), diff - lat)

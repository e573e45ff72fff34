"""The metronome LED: brightness per frame and flash onsets with sub-frame precision.

A frame's LED brightness is the mean grey level in the LED's image rectangle. With a box
exposure, the brightness plotted against the frame time rises over one exposure time centred
on the onset; the half-level crossing, linearly interpolated between the last dark and first
bright frame, is therefore the onset in the frame-timestamp base: exact when the exposure
fills the frame period, about 0.1 frame off at a 90 % exposure. Given the exposure time, the
lit fraction of a partly lit frame places the onset exactly (``exposure_s``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from visemecap.errors import InputError


def led_brightness(image: np.ndarray, roi: tuple[int, int, int, int]) -> float:
    """Mean grey level of ``image[y:y+h, x:x+w]`` for ``roi = (x, y, w, h)``."""
    x, y, w, h = roi
    box = image[y : y + h, x : x + w]
    if box.size == 0:  # the rectangle is outside the image
        return float("nan")
    # OpenCV's sum: one call, where NumPy's mean takes several (both sum the grey levels
    # exactly and divide once, so they agree to the bit)
    return cv2.sumElems(box)[0] / box.size


def locate_led(images: np.ndarray, size: int = 12) -> tuple[int, int, int, int]:
    """Find the LED as the ``size`` x ``size`` square that changes most over a stack of
    frames ``(n, height, width)`` spanning at least one flash. Returns ``(x, y, w, h)``."""
    stack = np.asarray(images, dtype=np.float32)
    spread = stack.max(axis=0) - stack.min(axis=0)
    h, w = spread.shape
    # box sum by integral image, so a single noisy pixel does not win
    ii = np.pad(spread, ((1, 0), (1, 0))).cumsum(0).cumsum(1)
    box = ii[size:, size:] - ii[:-size, size:] - ii[size:, :-size] + ii[:-size, :-size]
    y, x = np.unravel_index(int(np.argmax(box)), box.shape)
    return int(x), int(y), min(size, w - x), min(size, h - y)


@dataclass
class LedOnsets:
    """Flash onsets found in a brightness trace.

    Attributes
    ----------
    onset_ns : (k,) int64
        Onset times in the frames' host-ns base.
    frame : (k,) int64
        Position (in the trace) of the first bright frame of each flash.
    off_level, on_level : float
        Grey levels of the LED off and on.
    """

    onset_ns: np.ndarray
    frame: np.ndarray
    off_level: float
    on_level: float


def flash_onsets(
    host_ns,
    brightness,
    *,
    exposure_s: float | None = None,
    min_interval_s: float = 0.08,
    min_contrast: float = 10.0,
) -> LedOnsets:
    """Rising-edge onsets of LED flashes.

    Parameters
    ----------
    host_ns : (n,) int64
        Frame times (host ns), increasing.
    brightness : (n,) float
        LED brightness per frame (NaN = frame missing; such frames are skipped).
    exposure_s : float, optional
        Exposure time, with timestamps at mid-exposure. When given, a partly lit frame
        places the onset exactly (onset = exposure end - lit fraction x exposure); an onset
        between two exposures is put in the middle of the gap. Without it, the half-level
        crossing is interpolated between frame times.
    min_interval_s : float
        Edges closer than this to the previous onset are ignored (noise, flicker).
    min_contrast : float
        On minus off level below this means no flash was seen: empty result.

    An edge whose last dark and first bright frame are not consecutive (frames lost there:
    more than 1.5 median frame intervals apart) gives no onset rather than a wrong one.
    """
    t = np.asarray(host_ns, dtype=np.int64)
    b = np.asarray(brightness, dtype=np.float64)
    if t.shape != b.shape:
        raise InputError(f"host_ns {t.shape} and brightness {b.shape} differ in length")
    good = ~np.isnan(b)
    t, b, pos = t[good], b[good], np.nonzero(good)[0]
    empty = LedOnsets(np.zeros(0, np.int64), np.zeros(0, np.int64), np.nan, np.nan)
    if len(b) < 3:
        return empty
    period = float(np.median(np.diff(t)))
    off = float(np.median(b))
    on = float(np.percentile(b, 99.5))
    if on - off < min_contrast:
        return empty
    # hysteresis: an edge is a crossing of the mid level after being below the low level
    mid = 0.5 * (off + on)
    low = off + 0.25 * (on - off)
    onsets, frames = [], []
    last, prev_i = None, 0
    for i in np.nonzero((b[1:] >= mid) & (b[:-1] < mid))[0] + 1:
        if not (b[prev_i:i] < low).any():  # never went dark since the last onset
            continue
        if last is not None and (t[i] - last) < min_interval_s * 1e9:
            continue
        # local levels make the half-level robust to a drifting background
        before = b[max(i - 4, 0) : i]
        after = b[i + 1 : i + 4] if i + 1 < len(b) else b[i : i + 1]
        lo = float(np.median(before[before < mid])) if (before < mid).any() else off
        hi = float(np.median(after)) if len(after) else on
        hi = max(hi, b[i])
        half = 0.5 * (lo + hi)
        j = i
        while j > 0 and b[j - 1] >= half:  # the crossing may sit one frame earlier
            j -= 1
        if j == 0 or t[j] - t[j - 1] > 1.5 * period:
            continue  # frames lost around the edge: the onset is not where they would say
        if exposure_s is None:
            frac = (half - b[j - 1]) / (b[j] - b[j - 1])
            onset = t[j - 1] + frac * (t[j] - t[j - 1])
        else:
            # what counts as "fully lit" depends on the brightness noise of the lit frames
            noise = float(np.std(after)) if len(after) > 1 else 0.0
            margin = max(4 * noise / (hi - lo), 0.003)
            onset = _onset_from_exposure(
                t[j - 1], t[j], b[j - 1], b[j], lo, hi, exposure_s * 1e9, margin
            )
        onsets.append(int(round(onset)))
        frames.append(int(pos[j]))
        last, prev_i = onsets[-1], i
    return LedOnsets(np.asarray(onsets, np.int64), np.asarray(frames, np.int64), off, on)


def _onset_from_exposure(t_prev, t_next, b_prev, b_next, lo, hi, e_ns, margin):
    """Onset from the lit fraction of a partly lit frame (box exposure of ``e_ns``)."""
    f_prev = (b_prev - lo) / (hi - lo)
    f_next = (b_next - lo) / (hi - lo)
    if f_next < 1 - margin:  # the first bright frame was partly lit
        return t_next + e_ns / 2 - f_next * e_ns
    if f_prev > margin:  # the last dark frame already caught the start
        return t_prev + e_ns / 2 - f_prev * e_ns
    # between the two exposures: the middle of the unexposed gap
    return 0.5 * ((t_prev + e_ns / 2) + (t_next - e_ns / 2))

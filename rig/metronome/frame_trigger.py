"""The frame trigger (genlock): a pulse train at the camera rate on the metronome's clock.

A device that answers ``CAPS`` with ``FRAMES`` among its capabilities drives a trigger output
at ``fps`` pulses per second once told ``FRAMES <fps>`` (docs/metronome.md, "Frame trigger").
Pulse ``k`` of a train anchored at device time ``t_a`` rises at::

    t_k = t_a + round(k * 1e6 / fps) µs     (k = 0, 1, ...; halves round up)

computed in integers as ``t_a + (2 * k * 10**6 + fps) // (2 * fps)``, and is high for
``min(1000, (10**6 // fps) // 2)`` µs. The device's ``START`` puts beat 0 on a pulse, so with
``60 * fps / spm`` an integer every beat is a pulse.

:class:`FrameTrain` is that schedule on the link's unwrapped counter: the rig maps each
triggered frame to its pulse and the pulse through the beat clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Highest pulse rate protocol v1's FRAMES accepts, Hz (and the firmware drives).
MAX_FPS = 1000
#: Pulse width cap, µs (narrower when half the period is shorter).
PULSE_US = 1000


@dataclass(frozen=True)
class FrameTrain:
    """A running pulse train: rate (Hz, integer) and pulse 0's unwrapped device time (µs)."""

    fps: int
    anchor_us: int

    def __post_init__(self):
        if not 1 <= self.fps <= MAX_FPS:
            raise ValueError(f"frame trigger rate must be 1-{MAX_FPS} Hz, got {self.fps}")

    @property
    def period_us(self) -> float:
        return 1e6 / self.fps

    @property
    def width_us(self) -> int:
        """How long each pulse is high, µs."""
        return min(PULSE_US, (1_000_000 // self.fps) // 2)

    def pulse_us(self, k) -> np.ndarray:
        """Unwrapped device µs at which pulse(s) ``k`` (int or array, >= 0) rise: (n,) int64."""
        k = np.asarray(k, dtype=np.int64)
        return self.anchor_us + (2 * k * 1_000_000 + self.fps) // (2 * self.fps)

    def nearest(self, device_us) -> np.ndarray:
        """Index of the pulse nearest to each device time (µs, unwrapped): (n,) int64, may be
        negative before the anchor."""
        t = np.asarray(device_us, dtype=np.float64)
        k = np.round((t - self.anchor_us) * self.fps / 1e6).astype(np.int64)
        # the schedule is rounded to whole µs: look one pulse either side
        cand = k[..., None] + np.array([-1, 0, 1])
        err = np.abs(self.pulse_us(cand) - t[..., None])
        return np.take_along_axis(cand, np.argmin(err, axis=-1)[..., None], -1)[..., 0]

"""Cameras on the metronome's frame trigger (``cameras.trigger = "external"``).

The metronome pulses its trigger output at the cameras' rate, on its own clock
(:class:`~visemecap.rig.metronome.frame_trigger.FrameTrain`), and each triggered camera
exposes once per pulse. A frame's time is then not its (jittery, late) driver timestamp but
its pulse's device time mapped through the beat clock, plus half the exposure when the source
knows it (frame times are mid-exposure, as for free-running cameras). Which pulse a frame
belongs to comes from its timestamp: the pulse nearest to ``timestamp - delay``, ``delay``
being how long after its pulse the source stamps a frame (``cameras.trigger_delay_ms``, or
what the source reports). A frame further than a quarter period from that pulse is counted as
a mismatch (the delay is wrong or the camera is not triggered) and keeps its own timestamp.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from visemecap.errors import ConfigError
from visemecap.rig.metronome.frame_trigger import MAX_FPS, FrameTrain


def trigger_rate(config_path: str, cameras: list[tuple[str, str, float]]) -> int | None:
    """The frame trigger's rate for the cameras ``(name, trigger, nominal_fps)``: None when no
    camera is on ``external``.

    Raises
    ------
    ConfigError
        Triggered cameras that disagree on their rate, or a rate the trigger cannot give
        (a whole number of Hz, 1 to 1000).
    """
    rates = {name: fps for name, trigger, fps in cameras if trigger == "external"}
    if not rates:
        return None
    if len(set(rates.values())) > 1:
        raise ConfigError(
            config_path,
            "cameras.trigger",
            "the same fps for every camera on the one frame trigger",
            problem=f"rates {rates}",
        )
    fps = next(iter(rates.values()))
    if not (1 <= fps <= MAX_FPS and float(fps).is_integer()):
        raise ConfigError(
            config_path,
            "cameras.trigger",
            f"a whole number of frames per second, 1-{MAX_FPS}, for an external trigger",
            problem=f"fps {fps:g}",
        )
    return int(fps)


#: A simulated device in another process announces its counter's true line in host time here
#: (``h0_ns,start_us,ppm``: ``device_us = start_us + (host_ns - h0_ns) * (1 + ppm * 1e-6) /
#: 1000``), so that sim: cameras on external trigger expose on its true pulses.
SIM_CLOCK_ENV = "VISEMECAP_SIM_DEVICE_CLOCK"


def host_schedule(train: FrameTrain, fit) -> tuple[int, int, int, float] | None:
    """``(fps, anchor_us, anchor_ns, ns_per_us)``: the train in host time, for sim: cameras on
    external trigger. From a simulated device's announced clock (``SIM_CLOCK_ENV``) when
    there is one, else through the clock fit (None without one)."""
    line = os.environ.get(SIM_CLOCK_ENV)
    if line:
        h0_ns, start_us, ppm = (float(x) for x in line.split(","))
        ns_per_us = 1000.0 / (1 + ppm * 1e-6)
        return (
            train.fps,
            train.anchor_us,
            int(h0_ns + (train.anchor_us - start_us) * ns_per_us),
            ns_per_us,
        )
    if fit is None:
        return None
    return (train.fps, train.anchor_us, int(fit.to_host_ns(train.anchor_us)), fit.slope * 1000.0)


@dataclass
class TriggeredFrames:
    """One triggered camera's frame times.

    Attributes
    ----------
    delay_ns : float
        Source timestamp minus its pulse, ns.
    mid_exposure_ns : float
        Pulse to mid-exposure, ns (half the exposure; 0 when unknown).
    mismatched : int
        Frames no pulse was near (kept their own timestamps).
    """

    delay_ns: float
    mid_exposure_ns: float = 0.0
    mismatched: int = 0

    def frame_time(self, host_ns: int, train: FrameTrain | None, fit) -> int | None:
        """The frame's time from its pulse (host ns, mid-exposure), or None (no train or clock
        fit yet, or no pulse near: counted in ``mismatched``)."""
        if train is None or fit is None:
            return None
        device_us = fit.ref_us + (host_ns - self.delay_ns - fit.offset_ns) / (fit.slope * 1e3)
        pulse_us = int(train.pulse_us(train.nearest(device_us)))
        pulse_ns = int(fit.to_host_ns(pulse_us))
        if abs(host_ns - self.delay_ns - pulse_ns) > 0.25 * train.period_us * 1e3:
            self.mismatched += 1
            return None
        return pulse_ns + int(round(self.mid_exposure_ns))

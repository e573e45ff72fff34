"""Audio inputs behind one interface: a PortAudio device (through ``sounddevice``) or the
virtual microphone of the simulators.

A source calls ``on_block`` from its own thread with one :class:`AudioBlock` per block of
samples. Each block carries the position of its first sample in the stream and a host time
stamp of that sample, so the stream's sample clock can be mapped onto the host clock
(:mod:`visemecap.rig.audio.sample_clock`) whatever the sound card's own rate error.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from visemecap.errors import DeviceError

#: ``AudioBlock.flags``: samples were lost just before this block (the card's buffer overran)
OVERFLOW_BEFORE = 1


@dataclass(frozen=True)
class AudioBlock:
    """One block of samples.

    Attributes
    ----------
    stream_sample : position of the block's first sample in the stream (samples since the
        stream started, counting any the card lost).
    host_ns : host ``CLOCK_MONOTONIC`` time stamp of that sample, ns.
    pcm : (n, channels) int16 samples.
    flags : bit field, :data:`OVERFLOW_BEFORE`.
    """

    stream_sample: int
    host_ns: int
    pcm: np.ndarray
    flags: int = 0


@dataclass(frozen=True)
class AudioInput:
    """One input device as ``rig devices`` lists it."""

    index: int
    name: str
    channels: int
    default_samplerate: float
    host_api: str


class AudioUnavailable(DeviceError):
    """No PortAudio library, or no such input device."""


def _sounddevice():
    try:
        import sounddevice
    except OSError as exc:  # the Python binding is there, the PortAudio library is not
        raise AudioUnavailable(
            f"audio input needs the PortAudio library ({exc}); install it (Debian: "
            "apt install libportaudio2) or set [audio] device = \"off\""
        ) from None
    return sounddevice


def list_audio_inputs() -> list[AudioInput]:
    """Every PortAudio device with input channels (AudioUnavailable without PortAudio)."""
    sd = _sounddevice()
    apis = sd.query_hostapis()
    out = []
    for i, d in enumerate(sd.query_devices()):
        if d["max_input_channels"] > 0:
            out.append(
                AudioInput(
                    i,
                    d["name"],
                    int(d["max_input_channels"]),
                    float(d["default_samplerate"]),
                    apis[d["hostapi"]]["name"],
                )
            )
    return out


class PortAudioSource:
    """A PortAudio input stream. Block stamps come from PortAudio's ADC time of the block's
    first sample, moved onto ``CLOCK_MONOTONIC`` through the stream clock read in the same
    callback; where the host API gives no ADC time, from the callback's arrival minus the
    block's length and the stream's input latency."""

    stamp_kind = "adc"

    def __init__(self, device: str, samplerate: int, channels: int, block_ms: float):
        sd = _sounddevice()
        spec: int | str = int(device) if device.isdigit() else device
        try:
            info = sd.query_devices(spec, "input")
        except (ValueError, sd.PortAudioError) as exc:
            names = ", ".join(f"{a.index}: {a.name}" for a in list_audio_inputs()) or "none"
            raise AudioUnavailable(
                f"audio device {device!r}: {exc}; inputs on this machine: {names}"
            ) from None
        self.description = f"{info['name']} ({samplerate} Hz, {channels} ch)"
        self.samplerate, self.channels = int(samplerate), int(channels)
        self._blocksize = max(1, round(samplerate * block_ms / 1000))
        self._sd, self._spec = sd, spec
        self._stream = None
        self._count = 0

    def start(self, on_block: Callable[[AudioBlock], None]) -> None:
        def callback(indata, frames, t, status):
            now = time.monotonic_ns()
            adc = t.inputBufferAdcTime
            if adc > 0:
                host = now - round((self._stream.time - adc) * 1e9)
            else:
                host = now - round((frames / self.samplerate + self._stream.latency) * 1e9)
            flags = OVERFLOW_BEFORE if status.input_overflow else 0
            on_block(AudioBlock(self._count, host, indata.copy(), flags))
            self._count += frames

        try:
            self._stream = self._sd.InputStream(
                device=self._spec,
                samplerate=self.samplerate,
                channels=self.channels,
                dtype="int16",
                blocksize=self._blocksize,
                callback=callback,
            )
            self._stream.start()
        except self._sd.PortAudioError as exc:
            raise AudioUnavailable(f"audio device {self._spec!r}: cannot open: {exc}") from None

    def stop(self) -> None:
        if self._stream is not None:
            self._stream.stop()
            self._stream.close()
            self._stream = None


def open_audio(cfg, *, beat_times_ns: Callable[[], list[int]] | None = None, t0_ns: int = 0):
    """The source an ``[audio]`` table names (``cfg.device`` not ``"off"``).

    ``beat_times_ns``: for the virtual microphone, the virtual metronome's true beat times
    (host ns), where it clicks; ``t0_ns``: the host time its stream starts at (default now).
    """
    if cfg.device == "sim":
        from visemecap.simulators.virtual_microphone import VirtualMicrophone

        s = cfg.sim
        return VirtualMicrophone(
            samplerate=cfg.samplerate,
            channels=cfg.channels,
            block_ms=cfg.block_ms,
            ppm=s.ppm,
            latency_ms=s.latency_ms,
            stamp_jitter_us=s.stamp_jitter_us,
            noise_dbfs=s.noise_dbfs,
            click_dbfs=s.click_dbfs,
            speech=s.speech,
            voice=s.voice,
            seed=s.seed,
            beat_times_ns=beat_times_ns,
            t0_ns=t0_ns or None,
        )
    return PortAudioSource(cfg.device, cfg.samplerate, cfg.channels, cfg.block_ms)

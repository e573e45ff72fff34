"""Rig configuration files (TOML): metronome, cameras, take timing, recording limits.

``configs/rig/sim.toml`` runs with virtual devices only; ``configs/rig/example-v4l2.toml``
shows real hardware. Each key is declared once below (type, range, default, meaning) and the
key table in ``docs/rig.md`` is generated from these declarations. A malformed file raises
:class:`visemecap.errors.ConfigError` naming the file, the key path and what is allowed.
"""

from __future__ import annotations

from pathlib import Path

from msgspec.structs import replace

from visemecap.config_files import (
    Table,
    choice,
    decode_table,
    flag,
    integer,
    invalid,
    number,
    pair,
    read_toml,
    text,
)
from visemecap.errors import ConfigError, InputError
from visemecap.paths import CONFIGS
from visemecap.rig.frames import check_uri

RIG_CONFIGS = CONFIGS / "rig"

SEED = integer(0, 2**63 - 1, "random seed")


class RigSection(Table):
    """``[rig]``: what the rig is called."""

    name: text("rig name in logs and the session file (default: the file name)") | None = None
    simulated: flag("the session records virtual devices (marked in the file)") = False


class VirtualMetronomeConfig(Table):
    """``[metronome.sim]``: the in-process virtual metronome used when ``port = "sim"``."""

    ppm: number(-10_000, 10_000, "device clock error, parts per million") = 150.0
    jitter_ms: pair(number(0, 1000), "[min, max] one-way serial latency, ms") = (0.1, 5.0)
    start_us: integer(0, 2**32 - 1, "device counter at boot, us (32-bit)") = 4_294_000_000
    drop_rate: number(0, 1, "probability a line is lost") = 0.0
    corrupt_rate: number(0, 1, "probability a line is corrupted") = 0.0
    boot_s: number(0, 60, "input ignored after opening, s (an Arduino's reset)") = 0.0
    seed: SEED = 0

    def __post_init__(self):
        if self.jitter_ms[0] > self.jitter_ms[1]:
            invalid("jitter_ms", "[min, max] one-way latency in ms with min <= max", self.jitter_ms)


class MetronomeConfig(Table):
    """``[metronome]``: the serial metronome and its clock synchronisation."""

    port: text('pyserial port or URL, or "sim" for a virtual metronome') = "sim"
    baudrate: integer(
        300, 4_000_000, "serial line speed, baud (with transport = \"uart\": the UART's real rate)"
    ) = 115200
    transport: choice(
        "auto",
        "uart",
        "usb",
        doc="what carries the bytes: a UART behind a USB bridge (wire time at baudrate), native "
        "USB (no wire), or auto (from the USB ids, docs/metronome.md)",
    ) = "auto"
    sync_interval_s: number(0.01, 60, "period of TIME round trips, s") = 0.2
    hello_timeout_s: number(0.1, 600, "HELLO retries after opening (board reset), s") = 5.0
    lock_timeout_s: number(0.1, 3600, "wait for clock lock, s (then record, clock-not-locked)") = (
        30.0
    )
    lock_bound_ms: number(
        0.01, 100, "locked: the clock map's worst-case beat error over a take is within this, ms"
    ) = 0.5
    sim: VirtualMetronomeConfig = VirtualMetronomeConfig()


class CameraConfig(Table):
    """``[[cameras]]``: one camera; its source and frame rate are in ``uri``."""

    name: text("camera name, without '/'", pattern=r"^[^/]+$")
    uri: text("camera source: a v4l2:, file: or sim: URI")
    track: flag("run marker tracking (needs a layout, except on sim: sources)") = True
    store_every: integer(0, 1_000_000, "keep every Nth raw frame in the session (0: none)") = 0
    ring_slots: integer(2, 65_536, "frames buffered between capture and tracking") = 64
    layout: text("marker layout TOML made by `rig layout` (relative: to the config file)") = ""
    trigger: choice(
        "free",
        "external",
        doc="free-running, or exposed on the metronome's frame trigger (genlock, "
        "docs/metronome.md): the trigger runs at the camera's fps and each frame's time is its "
        "pulse's on the beat clock",
    ) = "free"
    trigger_delay_ms: (
        number(
            0,
            1000,
            "external: how long after its trigger pulse the source stamps a frame, ms (default: "
            "what the source reports, e.g. a sim: camera's half exposure + latency; else 0)",
        )
        | None
    ) = None
    video: choice(
        "off",
        "ffv1",
        "ffvhuff",
        doc="keep every frame as lossless video beside the session, for `toolkit retrack`: "
        "FFV1 in Matroska, or FFmpeg's HuffYUV in NUT (~5x cheaper to encode, ~15 % larger)",
    ) = "off"
    video_slots: integer(
        2, 65_536, "frames the video encoder may fall behind (more are left out, counted)"
    ) = 300

    def __post_init__(self):
        try:
            check_uri(self.uri)
        except InputError as exc:
            invalid("uri", "a camera URI as in docs/rig.md", problem=str(exc))


class TakeConfig(Table):
    """``[takes]``: how a take is timed and ordered."""

    count_in_beats: integer(0, 64, "beats shown before a take starts") = 3
    vcv_beats: integer(1, 256, "beats recorded per VCV take") = 4
    static_beats: integer(1, 256, "beats recorded per static take") = 4
    word_beats: integer(1, 256, "beats recorded per word take") = 8
    order: choice("fixed", "shuffle", doc="take order") = "fixed"
    seed: SEED = 0
    beat_timeout_beats: number(1, 100, "no beat for this many periods: metronome failed") = 4.0

    def beats_for(self, kind: str) -> int:
        return {"vcv": self.vcv_beats, "static": self.static_beats, "word": self.word_beats}[kind]


class VirtualMicrophoneConfig(Table):
    """``[audio.sim]``: the virtual microphone used when ``device = "sim"``: the virtual
    metronome's clicks on its true beats, the prompted item spoken by espeak-ng, noise."""

    ppm: number(-10_000, 10_000, "sample clock error against the host clock, ppm") = 40.0
    latency_ms: number(-1000, 1000, "constant error of the block time stamps, ms") = 0.0
    stamp_jitter_us: number(0, 100_000, "random error of each block's time stamp, us (sd)") = 100.0
    noise_dbfs: number(-140, 0, "background noise level, dB full scale (rms)") = -60.0
    click_dbfs: number(-60, 0, "click peak level, dB full scale") = -6.0
    speech: flag("speak the prompted item with espeak-ng (skipped if it is not installed)") = True
    voice: text("espeak-ng voice") = "es-419"
    seed: SEED = 0


class AudioConfig(Table):
    """``[audio]``: the microphone recorded with every session."""

    device: text(
        'input device: "off", "sim" (a virtual microphone), or a PortAudio device name or '
        "index as `rig devices` lists them"
    ) = "off"
    samplerate: integer(8000, 192_000, "sample rate, Hz") = 48_000
    channels: integer(1, 8, "channels recorded") = 1
    block_ms: number(1, 200, "samples handed over per block, ms") = 10.0
    click_window_ms: number(
        1, 200, "a metronome click is looked for within this of each beat, ms"
    ) = 20.0
    sim: VirtualMicrophoneConfig = VirtualMicrophoneConfig()


class RecordingConfig(Table):
    """``[recording]``: writer and disk limits."""

    min_free_mb: number(0, 10_000_000, "stop before the disk has less than this free, MB") = 500.0
    queue_items: integer(8, 1_000_000, "writer queue bound (frame batches, beats, samples)") = 512
    frame_batch: integer(1, 10_000, "frames per batch handed to the writer") = 30
    flush_interval_s: number(0.01, 3600, "how often the file is flushed, s") = 1.0
    status_interval_s: number(0.01, 3600, "how often the status line is written, s") = 1.0
    device_retry_s: number(0.01, 3600, "how often a lost camera is reopened, s") = 1.0
    fsync: flag("fsync the file at each take end and at close") = True
    allow_no_cameras: flag("record beats and clock samples only (a metronome test)") = False


class RigFile(Table):
    """The keys of a rig config file."""

    rig: RigSection = RigSection()
    metronome: MetronomeConfig = MetronomeConfig()
    cameras: tuple[CameraConfig, ...] = ()
    takes: TakeConfig = TakeConfig()
    recording: RecordingConfig = RecordingConfig()
    audio: AudioConfig = AudioConfig()

    def __post_init__(self):
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            invalid("cameras", "unique camera names", names)


class RigConfig(RigFile):
    """A rig config as loaded: the file's keys, where it came from and its text."""

    path: str = ""
    text: str = ""

    @property
    def name(self) -> str:
        return self.rig.name or (Path(self.path).stem if self.path else "rig")

    @property
    def simulated(self) -> bool:
        return self.rig.simulated

    def with_overrides(
        self,
        metronome: str | None = None,
        cameras: list[str] | None = None,
        layouts: str | Path | None = None,
    ) -> RigConfig:
        """The CLI's ``--metronome PORT`` and ``--camera URI`` (repeatable) replace the file's;
        ``--layout DIR`` gives every camera ``DIR/<name>.layout.toml``."""
        cfg = self
        if metronome:
            cfg = replace(cfg, metronome=replace(cfg.metronome, port=metronome))
        if cameras:
            old = list(cfg.cameras)
            new = []
            for i, uri in enumerate(cameras):
                check_uri(uri)  # InputError naming the URI and the parameter at fault
                base = old[i] if i < len(old) else CameraConfig(name=f"cam{i}", uri=uri)
                new.append(replace(base, uri=uri))
            cfg = replace(cfg, cameras=tuple(new))
        if layouts:
            cams = tuple(
                replace(c, layout=str(Path(layouts) / f"{c.name}.layout.toml")) for c in cfg.cameras
            )
            cfg = replace(cfg, cameras=cams)
        return cfg

    def require_cameras(self) -> None:
        """Refuse to record without a camera (the takes would hold no frames) unless the file
        says ``recording.allow_no_cameras = true``.

        Raises
        ------
        ConfigError
            naming the file and saying how to add one.
        """
        if not self.cameras and not self.recording.allow_no_cameras:
            raise ConfigError(
                self.path or "<rig config>",
                "cameras",
                "at least one camera to record: add a [[cameras]] table with name and uri "
                '(e.g. name = "left", uri = "v4l2:/dev/video0?fps=300") or pass --camera URI; '
                "for a metronome-only session set [recording] allow_no_cameras = true",
                problem="no cameras",
            )


def resolve_config_path(name: str | Path) -> Path:
    """A path, or the name of a shipped config (``sim`` -> ``configs/rig/sim.toml``)."""
    p = Path(name)
    if p.is_file():
        return p
    shipped = RIG_CONFIGS / (p.name if p.suffix == ".toml" else f"{p.name}.toml")
    if shipped.is_file() and len(p.parts) == 1:
        return shipped
    raise InputError(
        f"rig config {name}: no such file (shipped configs: "
        f"{', '.join(sorted(x.stem for x in RIG_CONFIGS.glob('*.toml')))})"
    )


def load_rig_config(path: str | Path) -> RigConfig:
    """Read and validate a rig config (a path or the name of a shipped one).

    Raises
    ------
    InputError
        The file is missing or unreadable.
    ConfigError
        The file is not UTF-8 TOML, or a key is unknown, malformed or out of range (the message
        names file and key path).
    """
    path = resolve_config_path(path)
    content, doc = read_toml(path)
    parsed = decode_table(doc, RigFile, path)
    fields = {f: getattr(parsed, f) for f in RigFile.__struct_fields__}
    # a layout named relative to the config file is found beside it, wherever rig runs
    fields["cameras"] = tuple(
        replace(c, layout=str(path.parent / c.layout))
        if c.layout and not Path(c.layout).is_absolute()
        else c
        for c in parsed.cameras
    )
    return RigConfig(**fields, path=str(path), text=content)

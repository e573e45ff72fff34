"""Rig configuration files (TOML): metronome, cameras, take timing, recording limits.

``configs/rig/sim.toml`` runs with virtual devices only; ``configs/rig/example-v4l2.toml``
shows real hardware. Every key is documented in ``docs/rig.md``. A malformed file raises
:class:`visemecap.errors.ConfigError` naming the file and the key.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from visemecap.errors import ConfigError, InputError
from visemecap.paths import CONFIGS

RIG_CONFIGS = CONFIGS / "rig"


@dataclass(frozen=True)
class VirtualMetronomeConfig:
    """Settings of the in-process virtual metronome used when ``metronome.port = "sim"``."""

    ppm: float = 150.0
    jitter_ms: tuple[float, float] = (0.1, 5.0)
    start_us: int = 4_294_000_000
    drop_rate: float = 0.0
    corrupt_rate: float = 0.0
    boot_s: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class MetronomeConfig:
    port: str = "sim"  # pyserial port/URL, or "sim" for a virtual metronome
    baudrate: int = 115200
    sync_interval_s: float = 0.2  # TIME round-trip period
    hello_timeout_s: float = 5.0
    lock_timeout_s: float = 10.0  # how long to wait for clock lock before a session
    sim: VirtualMetronomeConfig = field(default_factory=VirtualMetronomeConfig)


@dataclass(frozen=True)
class CameraConfig:
    name: str
    uri: str
    track: bool = True  # run marker tracking (needs a layout, or a sim: source)
    store_every: int = 0  # keep every Nth raw frame in the session (0: none)
    ring_slots: int = 64
    layout: str | None = None  # marker layout TOML from `rig layout` (relative: to the config)


@dataclass(frozen=True)
class TakeConfig:
    count_in_beats: int = 3  # beats shown before a take starts
    vcv_beats: int = 4  # beats recorded per take, by kind
    static_beats: int = 4
    word_beats: int = 8
    order: str = "fixed"  # "fixed" or "shuffle"
    seed: int = 0
    beat_timeout_beats: float = 4.0  # no beat for this many periods: the metronome failed

    def beats_for(self, kind: str) -> int:
        return {"vcv": self.vcv_beats, "static": self.static_beats, "word": self.word_beats}[kind]


@dataclass(frozen=True)
class RecordingConfig:
    min_free_mb: float = 500.0  # stop before the disk has less than this free
    queue_items: int = 512  # writer queue bound (frame batches, beats, samples)
    frame_batch: int = 30  # frames per batch handed to the writer
    flush_interval_s: float = 1.0
    status_interval_s: float = 1.0
    device_retry_s: float = 1.0  # how often a lost camera is reopened
    fsync: bool = True


@dataclass(frozen=True)
class RigConfig:
    path: str
    text: str
    name: str = "rig"
    simulated: bool = False
    metronome: MetronomeConfig = field(default_factory=MetronomeConfig)
    cameras: tuple[CameraConfig, ...] = ()
    takes: TakeConfig = field(default_factory=TakeConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)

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
                base = old[i] if i < len(old) else CameraConfig(name=f"cam{i}", uri=uri)
                new.append(replace(base, uri=uri))
            cfg = replace(cfg, cameras=tuple(new))
        if layouts:
            cams = tuple(
                replace(c, layout=str(Path(layouts) / f"{c.name}.layout.toml")) for c in cfg.cameras
            )
            cfg = replace(cfg, cameras=cams)
        return cfg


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


def _take(table: dict, key: str, kind, path, prefix: str, default, expected: str, check=None):
    if key not in table:
        return default
    value = table.pop(key)
    ok = isinstance(value, kind) and not (
        kind in (int, float, (int, float)) and isinstance(value, bool)
    )
    if ok and check is not None:
        ok = check(value)
    if not ok:
        raise ConfigError(path, f"{prefix}{key}", expected, value)
    return float(value) if kind == (int, float) else value


def _no_extra(table: dict, path, prefix: str, known: str) -> None:
    if table:
        key = next(iter(table))
        raise ConfigError(path, f"{prefix}{key}", f"one of: {known}", "unknown key")


def _section(doc: dict, key: str, path) -> dict:
    value = doc.pop(key, {})
    if not isinstance(value, dict):
        raise ConfigError(path, key, "a table", value)
    return dict(value)


def _positive(v) -> bool:
    return v > 0


def load_rig_config(path: str | Path) -> RigConfig:
    """Read and validate a rig config.

    Raises
    ------
    InputError
        The file is missing.
    ConfigError
        A key is malformed, unknown or out of range (the message names file and key).
    """
    path = resolve_config_path(path)
    text = path.read_text(encoding="utf-8")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "(file)", "valid TOML", str(exc)) from None
    num = (int, float)

    rig = _section(doc, "rig", path)
    name = _take(rig, "name", str, path, "rig.", path.stem, "a string")
    simulated = _take(rig, "simulated", bool, path, "rig.", False, "true or false")
    _no_extra(rig, path, "rig.", "name, simulated")

    m = _section(doc, "metronome", path)
    sim_t = m.pop("sim", {})
    if not isinstance(sim_t, dict):
        raise ConfigError(path, "metronome.sim", "a table", sim_t)
    sim_t = dict(sim_t)
    sp = "metronome.sim."
    jitter = _take(
        sim_t,
        "jitter_ms",
        list,
        path,
        sp,
        [0.1, 5.0],
        "[min, max] in ms",
        lambda v: len(v) == 2 and all(isinstance(x, num) and x >= 0 for x in v) and v[0] <= v[1],
    )
    sim = VirtualMetronomeConfig(
        ppm=_take(sim_t, "ppm", num, path, sp, 150.0, "a number (ppm)"),
        jitter_ms=(float(jitter[0]), float(jitter[1])),
        start_us=_take(
            sim_t,
            "start_us",
            int,
            path,
            sp,
            4_294_000_000,
            "an integer 0..2**32-1",
            lambda v: 0 <= v < 2**32,
        ),
        drop_rate=_take(
            sim_t, "drop_rate", num, path, sp, 0.0, "a probability 0..1", lambda v: 0 <= v <= 1
        ),
        corrupt_rate=_take(
            sim_t, "corrupt_rate", num, path, sp, 0.0, "a probability 0..1", lambda v: 0 <= v <= 1
        ),
        boot_s=_take(sim_t, "boot_s", num, path, sp, 0.0, "seconds >= 0", lambda v: v >= 0),
        seed=_take(sim_t, "seed", int, path, sp, 0, "an integer"),
    )
    _no_extra(sim_t, path, sp, "ppm, jitter_ms, start_us, drop_rate, corrupt_rate, boot_s, seed")
    mp = "metronome."
    metronome = MetronomeConfig(
        port=_take(
            m,
            "port",
            str,
            path,
            mp,
            "sim",
            "a serial port, pyserial URL or \"sim\"",
            lambda v: bool(v),
        ),
        baudrate=_take(m, "baudrate", int, path, mp, 115200, "a positive integer", _positive),
        sync_interval_s=_take(m, "sync_interval_s", num, path, mp, 0.2, "seconds > 0", _positive),
        hello_timeout_s=_take(m, "hello_timeout_s", num, path, mp, 5.0, "seconds > 0", _positive),
        lock_timeout_s=_take(m, "lock_timeout_s", num, path, mp, 10.0, "seconds > 0", _positive),
        sim=sim,
    )
    _no_extra(m, path, mp, "port, baudrate, sync_interval_s, hello_timeout_s, lock_timeout_s, sim")

    cams_raw = doc.pop("cameras", [])
    if not isinstance(cams_raw, list):
        raise ConfigError(path, "cameras", "an array of tables ([[cameras]])", cams_raw)
    cameras = []
    for i, c in enumerate(cams_raw):
        cp = f"cameras[{i}]."
        if not isinstance(c, dict):
            raise ConfigError(path, f"cameras[{i}]", "a table", c)
        c = dict(c)
        cam = CameraConfig(
            name=_take(
                c,
                "name",
                str,
                path,
                cp,
                None,
                "a name without '/'",
                lambda v: bool(v) and "/" not in v,
            ),
            uri=_take(
                c,
                "uri",
                str,
                path,
                cp,
                None,
                "a camera URI (v4l2:, file:, sim:)",
                lambda v: ":" in v,
            ),
            track=_take(c, "track", bool, path, cp, True, "true or false"),
            store_every=_take(
                c, "store_every", int, path, cp, 0, "an integer >= 0", lambda v: v >= 0
            ),
            ring_slots=_take(
                c, "ring_slots", int, path, cp, 64, "an integer >= 2", lambda v: v >= 2
            ),
            layout=_take(c, "layout", str, path, cp, None, "a layout file path", bool),
        )
        if cam.layout is not None and not Path(cam.layout).is_absolute():
            cam = replace(cam, layout=str(path.parent / cam.layout))
        if cam.name is None or cam.uri is None:
            raise ConfigError(
                path, cp + ("name" if cam.name is None else "uri"), "present", "missing"
            )
        _no_extra(c, path, cp, "name, uri, track, store_every, ring_slots, layout")
        cameras.append(cam)
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise ConfigError(path, "cameras", "unique camera names", names)

    t = _section(doc, "takes", path)
    tp = "takes."
    beats = lambda v: v >= 1  # noqa: E731
    takes = TakeConfig(
        count_in_beats=_take(
            t, "count_in_beats", int, path, tp, 3, "an integer >= 0", lambda v: v >= 0
        ),
        vcv_beats=_take(t, "vcv_beats", int, path, tp, 4, "an integer >= 1", beats),
        static_beats=_take(t, "static_beats", int, path, tp, 4, "an integer >= 1", beats),
        word_beats=_take(t, "word_beats", int, path, tp, 8, "an integer >= 1", beats),
        order=_take(
            t,
            "order",
            str,
            path,
            tp,
            "fixed",
            "\"fixed\" or \"shuffle\"",
            lambda v: v in ("fixed", "shuffle"),
        ),
        seed=_take(t, "seed", int, path, tp, 0, "an integer"),
        beat_timeout_beats=_take(
            t, "beat_timeout_beats", num, path, tp, 4.0, "a number >= 1", lambda v: v >= 1
        ),
    )
    _no_extra(
        t,
        path,
        tp,
        "count_in_beats, vcv_beats, static_beats, word_beats, order, seed, beat_timeout_beats",
    )

    r = _section(doc, "recording", path)
    rp = "recording."
    recording = RecordingConfig(
        min_free_mb=_take(r, "min_free_mb", num, path, rp, 500.0, "MB >= 0", lambda v: v >= 0),
        queue_items=_take(
            r, "queue_items", int, path, rp, 512, "an integer >= 8", lambda v: v >= 8
        ),
        frame_batch=_take(r, "frame_batch", int, path, rp, 30, "an integer >= 1", lambda v: v >= 1),
        flush_interval_s=_take(r, "flush_interval_s", num, path, rp, 1.0, "seconds > 0", _positive),
        status_interval_s=_take(
            r, "status_interval_s", num, path, rp, 1.0, "seconds > 0", _positive
        ),
        device_retry_s=_take(r, "device_retry_s", num, path, rp, 1.0, "seconds > 0", _positive),
        fsync=_take(r, "fsync", bool, path, rp, True, "true or false"),
    )
    _no_extra(
        r,
        path,
        rp,
        "min_free_mb, queue_items, frame_batch, flush_interval_s, "
        "status_interval_s, device_retry_s, fsync",
    )
    _no_extra(doc, path, "", "rig, metronome, cameras, takes, recording")
    return RigConfig(str(path), text, name, simulated, metronome, tuple(cameras), takes, recording)

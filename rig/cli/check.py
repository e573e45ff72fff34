"""``rig check``: open every device of a rig config for a few seconds and report."""

from __future__ import annotations

import math
import time

MIN_SECONDS, MAX_SECONDS = 0.5, 3600.0  # a beat at 120 spm; an hour


def register(sub) -> None:
    p = sub.add_parser(
        "check",
        description="Open the metronome, every camera and the microphone of a rig config for "
        "a few seconds (nothing is recorded) and report: metronome firmware, clock drift, "
        "offset and round-trip spread, beat rate; per camera frames per second, drops, "
        "stalls and markers found; the microphone's rate error, time-stamp spread and level; "
        "for cameras that keep video (video = ffv1|ffvhuff), the encoder's CPU per frame at "
        "the camera's size and the margin to real time for all cameras together; and the "
        "machine's own stalls while the devices ran (CPU time a virtual machine's host took, "
        "the longest late wake-up of an independent sleeper) against what the cameras' driver "
        "buffers hold (a warning, not a failure). Exits 1 when a device fails or the video "
        "cannot be encoded in real time.",
    )
    p.add_argument("--config", required=True, help="rig config TOML, or a shipped name (sim)")
    p.add_argument(
        "--seconds",
        type=float,
        default=5.0,
        help=f"how long to run, {MIN_SECONDS:g} to {MAX_SECONDS:g} s (default 5)",
    )
    p.add_argument("--metronome", default=None, metavar="PORT", help="override the metronome port")
    p.add_argument(
        "--camera",
        action="append",
        default=None,
        metavar="URI",
        help="override camera URIs (in order)",
    )
    p.set_defaults(func=run)


def _check_metronome(cfg, seconds: float) -> list[str]:
    from visemecap.rig.metronome.link import MetronomeLink

    sim = None
    port = cfg.metronome.port
    if port == "sim":
        from visemecap.rig.daemon import start_virtual_metronome

        sim = start_virtual_metronome(cfg.metronome.sim)
        port = sim.port
    beats = []
    link = MetronomeLink(
        port,
        baudrate=cfg.metronome.baudrate,
        transport=cfg.metronome.transport,
        on_beat=beats.append,
        sync_interval_s=cfg.metronome.sync_interval_s,
        hello_timeout_s=cfg.metronome.hello_timeout_s,
    )
    try:
        info = link.open()
        link.set_tempo(120)
        link.start()
        time.sleep(seconds)
        link.stop()
        fit = link.clock.fit
        lines = [
            f"metronome {cfg.metronome.port}: firmware {info.firmware}, protocol {info.protocol}",
            f"  beats {len(beats)} in {seconds:g} s at 120 spm (expected ~{int(seconds * 2)})",
            f"  clock drift {fit.drift_ppm:+.1f} ppm, offset (host - device) "
            f"{fit.offset_at_ns(time.monotonic_ns()) / 1e6:+.3f} ms, band half-width "
            f"{fit.spread_ns / 1e3:.0f} us over {link.clock.n_samples} round trips, "
            f"{'LOCKED' if link.locked else 'NOT LOCKED'}",
            f"  bad lines {link.parser.stats.bad}, malformed {link.stats.malformed}, "
            f"timeouts {link.stats.timeouts}",
        ]
        return lines
    finally:
        link.close()
        if sim is not None:
            sim.close()


def _check_camera(cam, seconds: float) -> list[str]:
    import numpy as np

    from visemecap.rig.frames import open_source
    from visemecap.rig.ring import CaptureEvent, CaptureWorker

    probe = open_source(cam.uri, cam.name)
    tracking = probe.tracking_config() if cam.track and hasattr(probe, "tracking_config") else None
    w = CaptureWorker(cam.uri, cam.name, tracking=tracking, n_slots=cam.ring_slots)
    w.start()
    times, seen, drops, stalls = [], [], 0, 0
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            item = w.get(timeout_s=0.1)
            if item is None:
                continue
            if isinstance(item, CaptureEvent):
                drops += item.count if item.kind == "drop" else 0
                stalls += item.kind == "stall"
                if item.kind in ("disconnect", "end"):
                    return [f"camera {cam.name}: FAILED: {item.message.splitlines()[0]}"]
                continue
            times.append(item.record.host_ns)
            if item.markers2d is not None:
                seen.append(int(np.isfinite(item.markers2d[:, 0]).sum()))
            w.release()
    finally:
        w.stop()
    fps = (len(times) - 1) / ((times[-1] - times[0]) / 1e9) if len(times) > 1 else 0.0
    n_m = len(tracking.marker_names) if tracking is not None else 0
    mk = f", markers {np.mean(seen):.1f}/{n_m}" if seen else ""
    return [
        f"camera {cam.name} {cam.uri}: {w.width}x{w.height}, {len(times)} frames, {fps:.1f} fps "
        f"(nominal {w.nominal_fps:g}), drops {drops}, stalls {stalls}{mk}"
    ]


def _check_audio(cfg, seconds: float) -> list[str]:
    import numpy as np

    from visemecap.rig.audio.recorder import AudioRecorder
    from visemecap.rig.audio.source import open_audio

    a = cfg.audio
    rec = AudioRecorder(open_audio(a), lambda *block: True, keep_s=seconds + 1)
    rec.start()
    try:
        time.sleep(seconds)
    finally:
        rec.stop()
    clock = rec.clock()
    if clock is None or not rec.recent:
        return [f"audio {a.device}: FAILED: no sound arrived in {seconds:g} s"]
    pcm = np.concatenate([b.pcm for b in rec.recent]).astype(np.float64) / 32768
    rms = float(np.sqrt(np.mean(pcm**2)))
    return [
        f"audio {a.device}: {rec.source.description}, {len(pcm) / a.samplerate:.1f} s",
        f"  rate {clock.rate_hz:.2f} Hz ({clock.ppm(a.samplerate):+.1f} ppm on the host clock), "
        f"time-stamp spread {clock.spread_ns / 1e3:.0f} us over {clock.n_stamps} blocks",
        f"  level rms {20 * np.log10(max(rms, 1e-12)):.1f} dBFS, peak "
        f"{20 * np.log10(max(float(np.abs(pcm).max()), 1e-12)):.1f} dBFS, blocks dropped "
        f"{rec.dropped_blocks}, overruns {rec.overflows}",
    ]


def _check_video(cameras, n_frames: int = 150) -> list[str]:
    """Encode ``n_frames`` frames at each video camera's size with its codec and say whether
    this machine keeps up with all of them at their nominal rates (each encoder is one
    process: it needs less than one core; together they need less than the machine has)."""
    import os

    from visemecap.rig.frames import open_source
    from visemecap.rig.video import encoder_speed

    lines, need = [], 0.0
    for cam in cameras:
        if cam.video == "off":
            continue
        probe = open_source(cam.uri, cam.name)
        sp = encoder_speed(cam.video, probe.width, probe.height, probe.nominal_fps, None, n_frames)
        cores = sp.ms_per_frame * probe.nominal_fps / 1e3
        need += cores
        ok = cores < 1.0
        lines.append(
            f"video {cam.name} ({cam.video}, {probe.width}x{probe.height} at "
            f"{probe.nominal_fps:g} fps): {sp.ms_per_frame:.2f} ms/frame CPU over {sp.frames} "
            f"frames, {100 * cores:.0f} % of a core"
            + ("" if ok else " FAILED: one encoder process cannot keep up with this camera")
        )
    if lines:
        have = len(os.sched_getaffinity(0))
        margin = have / need if need else float("inf")
        ok = margin > 1.0
        lines.append(
            f"video encoding of all cameras needs {need:.2f} of {have} cores: margin "
            f"{margin:.1f}x real time (tracking needs its share too)"
            + (
                ""
                if ok
                else ' FAILED: this machine cannot encode every camera in real time; use video = '
                '"ffvhuff" (about 5x cheaper than ffv1), a lower frame rate or size, or turn '
                'video off (frames would be left out of the video, counted in the session)'
            )
        )
    return lines


def _host_lines(cameras, stalls) -> list[str]:
    """The machine's stalls against the shortest time a live camera's driver buffers hold."""
    from visemecap.rig.frames import open_source
    from visemecap.rig.host_stalls import is_virtual_machine

    held = []
    for cam in cameras:
        probe = open_source(cam.uri, cam.name)
        buffers = getattr(probe, "buffers", None)
        if buffers and getattr(probe, "pace", "realtime") == "realtime":
            held.append(1e3 * buffers / probe.nominal_fps)
    machine = "a virtual machine" if is_virtual_machine() else "no hypervisor seen"
    if not held:
        return [f"host ({machine}): " + stalls.summary()]
    tolerance = min(held)
    line = f"host ({machine}): " + stalls.summary(tolerance, "the cameras' driver buffers")
    if stalls.longer_than(tolerance):
        line += (
            "\n  WARNING: the whole machine stopped for longer than the cameras' driver buffers "
            "last: frames are lost in such stalls whatever the rig does. Record on a machine "
            "of its own (not a shared virtual one), or at a lower frame rate"
        )
    return [line]


def run(args) -> int:
    from visemecap.errors import UsageError, VisemecapError
    from visemecap.rig.config import load_rig_config

    if not (math.isfinite(args.seconds) and MIN_SECONDS <= args.seconds <= MAX_SECONDS):
        raise UsageError(
            f"--seconds {args.seconds:g}: expected {MIN_SECONDS:g} to {MAX_SECONDS:g} seconds"
        )
    cfg = load_rig_config(args.config).with_overrides(args.metronome, args.camera)
    checks = [(f"metronome {cfg.metronome.port}", lambda: _check_metronome(cfg, args.seconds))]
    checks += [
        (f"camera {c.name}", lambda c=c: _check_camera(c, args.seconds)) for c in cfg.cameras
    ]
    if cfg.audio.device != "off":
        checks.append((f"audio {cfg.audio.device}", lambda: _check_audio(cfg, args.seconds)))
    from visemecap.rig.host_stalls import StallWitness

    failed = False
    with StallWitness() as witness:  # the machine's own stalls while the devices run
        for name, check in checks:
            try:
                lines = check()
            except VisemecapError as exc:
                lines = [f"{name}: FAILED: {exc}"]
            failed |= any("FAILED" in ln for ln in lines)
            for line in lines:
                print(line)
    for line in _check_video(cfg.cameras):
        failed |= "FAILED" in line
        print(line)
    for line in _host_lines(cfg.cameras, witness.stalls()):
        print(line)
    return 1 if failed else 0

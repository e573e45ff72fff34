"""A summary of a raw session file (what ``rig inspect`` prints): the figures as a dict
(:func:`raw_summary`, also printed as JSON by ``rig inspect --json``) and as text
(:func:`summarise_raw`, drawn from the same dict)."""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np

from visemecap.rig.session_file import RawSession


def _measured_fps(host_ns: np.ndarray, segment: np.ndarray) -> float | None:
    """Mean frame rate over each segment's span (frames - 1 over seconds)."""
    frames, seconds = 0, 0.0
    for seg in np.unique(segment):
        h = host_ns[segment == seg]
        if len(h) > 1:
            frames += len(h) - 1
            seconds += (h[-1] - h[0]) * 1e-9
    return frames / seconds if seconds > 0 else None


def _frames_in_takes(s: RawSession, host_ns, segment, takes) -> int:
    by_segment = {seg: np.sort(host_ns[segment == seg]) for seg in np.unique(segment)}
    n = 0
    for t in takes:
        start, end, seg = s.take_window(t.take_id)
        h = by_segment.get(seg)
        if h is not None:
            stop = np.searchsorted(h, np.iinfo(np.int64).max if end is None else end, "right")
            n += int(stop - np.searchsorted(h, start, "left"))
    return n


def _audio(s: RawSession) -> dict | None:
    """The microphone: rate, length, and the clicks' offsets from the beats (ms)."""
    a = s.audio
    if a is None:
        return None
    c = s.click_checks()
    return {
        "device": a.device,
        "samplerate": a.samplerate,
        "channels": a.channels,
        "seconds": a.n_samples / a.samplerate,
        "blocks": a.n_blocks,
        "click_checks": len(c["take_id"]),
        "click_offset_median_ms": float(np.median(c["median_offset_ns"])) / 1e6
        if len(c["take_id"])
        else None,
        "click_offset_max_abs_ms": float(np.max(c["max_abs_offset_ns"])) / 1e6
        if len(c["take_id"])
        else None,
    }


def _stats(values) -> dict | None:
    v = np.asarray(values, float)
    if not v.size:
        return None
    return {
        "min": float(v.min()),
        "median": float(np.median(v)),
        "max": float(v.max()),
        "total": float(v.sum()),
    }


def _beat_numbers(s: RawSession, ev) -> dict:
    """Beats by the device's numbers: the takes with gaps (numbers that never arrived) and
    the beat lines rejected (repeated, backwards, off-tempo numbers), per take and from the
    link's final counters (the ``metronome-stats`` event of each writer segment, summed)."""
    gaps = [
        {"take_id": t.take_id, "status": t.status, "missing": list(t.beats.missing)}
        for t in s.takes
        if t.beats is not None and t.beats.missing
    ]
    link: dict[str, int] = {}
    checks = set()
    for kind, msg in zip(ev.kind, ev.message):
        if kind != "metronome-stats":
            continue
        for word in msg.split():
            key, _, value = word.partition("=")
            if key == "check":
                checks.add(value)
            elif (key.startswith("rejected_") or key == "beats_missing") and value.isdigit():
                link[key] = link.get(key, 0) + int(value)
    return {
        "takes_with_gaps": gaps,
        "rejected_in_takes": sum(t.beats.rejected for t in s.takes if t.beats is not None),
        "link": link,
        "line_check": sorted(checks),
    }


def _config_changes(s: RawSession) -> list[dict]:
    """Per resumed segment, how its cameras differ from the segment before with a stored
    config (rig/config_changes.py); segments with the same cameras are left out."""
    from visemecap.rig.config_changes import camera_changes, cameras_of

    out, last = [], None
    for seg, text in sorted(s.segment_configs().items()):
        if text is None:
            continue
        if last is not None:
            changes = camera_changes(last[1], cameras_of(text))
            if changes:
                out.append({"segment": seg, "since": last[0], "changes": changes})
        last = (seg, text)
    return out


def raw_summary(s: RawSession, list_takes: bool = False) -> dict:
    """The figures of an open raw session, JSON-ready: format, session metadata (without the
    rig config text), take counts by status and kind, durations (s) by status, cameras
    (frames, measured fps, frames in complete takes, drops, stored images, LED latency ms),
    the microphone (rate, length, click offsets ms; None without one), beats (count, median
    interval s), clock-sync samples, events by kind, and with ``list_takes`` every take's
    record."""
    m = s.metadata
    segs = s.segments()
    meta = dataclasses.asdict(m)
    meta.pop("rig_config_toml")
    complete = [t for t in s.takes if t.status == "complete"]
    cameras = []
    for name, c in s.cameras.items():
        host_ns, segment = s.frame_times(name)
        cameras.append(
            {
                "name": name,
                "uri": c.uri,
                "width": c.width,
                "height": c.height,
                "nominal_fps": c.nominal_fps,
                "markers": len(c.marker_names),
                "frames": c.n_frames,
                "measured_fps": _measured_fps(host_ns, segment),
                "frames_in_complete_takes": _frames_in_takes(s, host_ns, segment, complete),
                "drop_records": c.n_drops,
                "dropped_frames": c.dropped_frames,
                "stored_images": c.n_images,
                "led_latency_ms": None if c.latency_ns is None else c.latency_ns * 1e-6,
                "led_latency_spread_ms": None if c.spread_ns is None else c.spread_ns * 1e-6,
            }
        )
    b = s.beats()
    interval = None
    if len(b) > 1:
        gaps = np.diff(b.host_ns[b.segment == b.segment[-1]]) * 1e-9
        gaps = gaps[gaps > 0]
        interval = float(np.median(gaps)) if gaps.size else None
    ev = s.events()
    out = {
        "file": str(s.path),
        "format": "visemecap.raw",
        "format_version": s.format_version,
        "software_version": s.software_version,
        "segments": [dataclasses.asdict(g) for g in segs],
        "config_changes": _config_changes(s),
        "session": meta,
        "takes": s.status_counts(),
        "kinds": dict(sorted(Counter(t.kind for t in s.takes).items())),
        "durations_s": {
            status: _stats([t.duration_s for t in s.takes if t.status == status])
            for status in ("complete", "aborted", "superseded")
        },
        "not_complete": {
            status: [
                {"take_id": t.take_id, "reason": t.reason} for t in s.takes if t.status == status
            ]
            for status in ("incomplete", "aborted")
        },
        "cameras": cameras,
        "audio": _audio(s),
        "beats": len(b),
        "beat_interval_s": interval,
        "clock_sync_samples": len(s.sync_samples()),
        "beat_numbers": _beat_numbers(s, ev),
        "events": dict(sorted(Counter(ev.kind).items())),
    }
    if list_takes:
        out["take_list"] = [dataclasses.asdict(t) | {"duration_s": t.duration_s} for t in s.takes]
    return out


def summarise_raw(s: RawSession, list_takes: bool = False) -> str:
    """Multi-line text summary of an open raw session."""
    d = raw_summary(s, list_takes)
    m = d["session"]
    segs = d["segments"]
    speed = "mixed" if m["speed_spm"] is None else f"{m['speed_spm']:g} spm"
    lines = [
        f"raw session  {d['file']}",
        f"  format      visemecap.raw v{d['format_version']}, written by visemecap "
        f"{d['software_version']}; opened by {len(segs)} writer segment(s)"
        + (f", last {segs[-1]['mode']} at {segs[-1]['opened_utc']}" if segs else ""),
        f"  session     {m['session_id']}  speaker {m['speaker']}  speed "
        f"{speed}  "
        f"{'SIMULATED' if m['simulated'] else 'recorded'}  created {m['created_utc']}",
    ]
    for c in d["config_changes"]:
        lines.append(
            f"  config      segment {c['segment']} ran with other cameras than segment "
            f"{c['since']}: " + "; ".join(c["changes"])
        )
    n_takes = sum(d["takes"].values())
    lines.append(
        f"  takes       {n_takes}: " + ", ".join(f"{v} {k}" for k, v in d["takes"].items())
    )
    if d["kinds"]:
        lines.append("  kinds       " + ", ".join(f"{v} {k}" for k, v in d["kinds"].items()))
    for status, st in d["durations_s"].items():
        if st:
            lines.append(
                f"  durations   {status}: min {st['min']:.2f} s, median {st['median']:.2f} s, "
                f"max {st['max']:.2f} s, total {st['total']:.1f} s"
            )
    for status, ids in d["not_complete"].items():
        if ids:
            shown = ", ".join(
                t["take_id"] + (f" ({t['reason']})" if t["reason"] else "") for t in ids[:8]
            )
            more = f" and {len(ids) - 8} more" if len(ids) > 8 else ""
            lines.append(f"  {status:<11} {shown}{more}")
    if not d["cameras"]:
        lines.append("  cameras     none (no 2D data recorded)")
    for c in d["cameras"]:
        lat = (
            ""
            if c["led_latency_ms"] is None
            else f", LED latency {c['led_latency_ms']:.2f} ms ± {c['led_latency_spread_ms']:.2f}"
        )
        fps = c["measured_fps"]
        lines.append(
            f"  camera {c['name']}  {c['uri']}  {c['width']}x{c['height']} @ "
            f"{c['nominal_fps']:g} fps, {c['markers']} markers: {c['frames']} frames"
            + ("" if fps is None else f" ({fps:.1f} fps measured)")
            + f", {c['frames_in_complete_takes']} in complete takes, {c['drop_records']} drop "
            f"record(s) ({c['dropped_frames']} frames lost), {c['stored_images']} stored "
            f"images{lat}"
        )
    a = d["audio"]
    if a is not None:
        clicks = (
            f"; clicks in {a['click_checks']} takes: click - beat median "
            f"{a['click_offset_median_ms']:+.3f} ms, max |offset| "
            f"{a['click_offset_max_abs_ms']:.3f} ms"
            if a["click_checks"]
            else ""
        )
        lines.append(
            f"  audio       {a['device']}: {a['samplerate']} Hz, {a['channels']} ch, "
            f"{a['seconds']:.1f} s in {a['blocks']} blocks{clicks}"
        )
    beat_line = f"  beats       {d['beats']}"
    if d["beat_interval_s"]:
        iv = d["beat_interval_s"]
        beat_line += f" (median interval {iv:.3f} s = {60 / iv:.1f} per min)"
    lines.append(beat_line + f", clock-sync samples {d['clock_sync_samples']}")
    bn = d["beat_numbers"]
    rejected = sum(v for k, v in bn["link"].items() if k.startswith("rejected_"))
    check = "/".join(bn["line_check"]) or "not recorded"
    lines.append(
        f"  beat lines  line check {check}; {bn['link'].get('beats_missing', 0)} beat number(s) "
        f"never arrived, {rejected} beat line(s) rejected"
        + (
            " ("
            + ", ".join(f"{k[9:]} {v}" for k, v in bn["link"].items() if k[:9] == "rejected_" and v)
            + ")"
            if rejected
            else ""
        )
        + f", {bn['rejected_in_takes']} during takes"
    )
    if bn["takes_with_gaps"]:
        shown = ", ".join(
            f"{g['take_id']} ({g['status']}, beat {' '.join(map(str, g['missing']))} missing)"
            for g in bn["takes_with_gaps"][:8]
        )
        more = len(bn["takes_with_gaps"]) - 8
        lines.append(f"  beat gaps   {shown}" + (f" and {more} more" if more > 0 else ""))
    ev = d["events"]
    lines.append(
        f"  events      {sum(ev.values())}"
        + (": " + ", ".join(f"{k} x{v}" for k, v in ev.items()) if ev else "")
    )
    if list_takes:
        lines.append("  take_id  item  rep  speed  kind  status  duration_s  segment  note")
        for t in d["take_list"]:
            note = t["reason"] or (f"supersedes {t['supersedes']}" if t["supersedes"] else "")
            if t["beats"] and t["beats"]["missing"]:
                note = f"{note} beats missing {' '.join(map(str, t['beats']['missing']))}".strip()
            dur = "-" if t["duration_s"] is None else f"{t['duration_s']:.3f}"
            lines.append(
                f"  {t['take_id']}  {t['item']}  {t['repetition']}  {t['speed_spm']:g}  "
                f"{t['kind']}  {t['status']}  {dur}  {t['segment']}  {note}".rstrip()
            )
    return "\n".join(lines)

"""A text summary of a raw session file (what ``rig inspect`` prints)."""

from __future__ import annotations

from collections import Counter

import numpy as np

from visemecap.rig.session_file import RawSession


def _secs(values) -> str:
    v = np.asarray(values, float)
    return (
        f"min {v.min():.2f} s, median {np.median(v):.2f} s, max {v.max():.2f} s, "
        f"total {v.sum():.1f} s"
    )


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


def _audio_line(s: RawSession) -> str:
    """The microphone: rate, length, and the clicks' offsets from the beats."""
    a = s.audio
    line = (
        f"  audio       {a.device}: {a.samplerate} Hz, {a.channels} ch, "
        f"{a.n_samples / a.samplerate:.1f} s in {a.n_blocks} blocks"
    )
    c = s.click_checks()
    if len(c["take_id"]):
        line += (
            f"; clicks in {len(c['take_id'])} takes: click - beat median "
            f"{np.median(c['median_offset_ns']) / 1e6:+.3f} ms, max |offset| "
            f"{np.max(c['max_abs_offset_ns']) / 1e6:.3f} ms"
        )
    return line


def summarise_raw(s: RawSession, list_takes: bool = False) -> str:
    """Multi-line text summary of an open raw session."""
    m = s.metadata
    segs = s.segments()
    lines = [
        f"raw session  {s.path}",
        f"  format      visemecap.raw v{s.format_version}, written by visemecap "
        f"{s.software_version}; opened by {len(segs)} writer segment(s)"
        + (f", last {segs[-1].mode} at {segs[-1].opened_utc}" if segs else ""),
        f"  session     {m.session_id}  speaker {m.speaker}  speed "
        f"{'mixed' if m.speed_spm is None else f'{m.speed_spm:g} spm'}  "
        f"{'SIMULATED' if m.simulated else 'recorded'}  created {m.created_utc}",
    ]
    counts = s.status_counts()
    lines.append(
        f"  takes       {len(s.takes)}: " + ", ".join(f"{v} {k}" for k, v in counts.items())
    )
    kinds = Counter(t.kind for t in s.takes)
    if kinds:
        lines.append("  kinds       " + ", ".join(f"{v} {k}" for k, v in sorted(kinds.items())))
    for status in ("complete", "aborted", "superseded"):
        d = [t.duration_s for t in s.takes if t.status == status]
        if d:
            lines.append(f"  durations   {status}: {_secs(d)}")
    for status in ("incomplete", "aborted"):
        ids = [t for t in s.takes if t.status == status]
        if ids:
            shown = ", ".join(t.take_id + (f" ({t.reason})" if t.reason else "") for t in ids[:8])
            more = f" and {len(ids) - 8} more" if len(ids) > 8 else ""
            lines.append(f"  {status:<11} {shown}{more}")
    complete = [t for t in s.takes if t.status == "complete"]
    if not s.cameras:
        lines.append("  cameras     none (no 2D data recorded)")
    for name, c in s.cameras.items():
        host_ns, segment = s.frame_times(name)
        fps = _measured_fps(host_ns, segment)
        in_takes = _frames_in_takes(s, host_ns, segment, complete)
        lat = (
            ""
            if c.latency_ns is None
            else f", LED latency {c.latency_ns * 1e-6:.2f} ms ± {c.spread_ns * 1e-6:.2f}"
        )
        lines.append(
            f"  camera {name:<5}{c.uri}  {c.width}x{c.height} @ {c.nominal_fps:g} fps, "
            f"{len(c.marker_names)} markers: {c.n_frames} frames"
            + ("" if fps is None else f" ({fps:.1f} fps measured)")
            + f", {in_takes} in complete takes, {c.n_drops} drop record(s) "
            f"({c.dropped_frames} frames lost), {c.n_images} stored images{lat}"
        )
    if s.audio is not None:
        lines.append(_audio_line(s))
    b = s.beats()
    beat_line = f"  beats       {len(b)}"
    if len(b) > 1:
        gaps = np.diff(b.host_ns[b.segment == b.segment[-1]]) * 1e-9
        gaps = gaps[gaps > 0]
        if gaps.size:
            beat_line += (
                f" (median interval {np.median(gaps):.3f} s = {60 / np.median(gaps):.1f} per min)"
            )
    lines.append(beat_line + f", clock-sync samples {len(s.sync_samples())}")
    ev = s.events()
    kinds = Counter(ev.kind)
    lines.append(
        f"  events      {len(ev)}"
        + (": " + ", ".join(f"{k} x{v}" for k, v in sorted(kinds.items())) if kinds else "")
    )
    if list_takes:
        lines.append("  take_id  item  rep  speed  kind  status  duration_s  segment  note")
        for t in s.takes:
            note = t.reason or (f"supersedes {t.supersedes}" if t.supersedes else "")
            dur = "-" if t.duration_s is None else f"{t.duration_s:.3f}"
            lines.append(
                f"  {t.take_id}  {t.item}  {t.repetition}  {t.speed_spm:g}  {t.kind}  "
                f"{t.status}  {dur}  {t.segment}  {note}".rstrip()
            )
    return "\n".join(lines)

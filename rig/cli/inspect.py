"""``rig inspect FILE``: a summary of a raw session or analysis file.

Exits 3 (InputError) with a clear message on a missing, truncated, corrupt or foreign file,
and at once (no waiting) on a session a live rig is still writing.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from visemecap.rig.session_file import ANALYSIS_FORMAT, RawSession, file_format


def register(sub) -> None:
    p = sub.add_parser(
        "inspect",
        help="summarise a raw session or analysis file",
        description="Print a summary of a visemecap raw session file (takes by status, "
        "durations, frames per camera, drops, beats, events) or analysis file "
        "(takes, labels by source, truth, library, evaluations). Exits 3 with a "
        "message when the file is missing, truncated, corrupt, not a visemecap "
        "file, or still being written by a running rig.",
    )
    p.add_argument("file", help="raw session (.h5) or analysis file")
    p.add_argument("--takes", action="store_true", help="also list every take, one per line")
    p.set_defaults(func=run)


def run(args) -> int:
    if file_format(args.file) == ANALYSIS_FORMAT:
        # the one place rig reads a toolkit file: a user-facing convenience, read-only
        from visemecap.toolkit.analysis_file import AnalysisFile

        with AnalysisFile.open(args.file, "r") as a:
            print(summarise_analysis(a, list_takes=args.takes))
        return 0
    with RawSession.open(args.file) as s:
        print(summarise_raw(s, list_takes=args.takes))
    return 0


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


def summarise_analysis(a, list_takes: bool = False) -> str:
    """Multi-line text summary of an open :class:`toolkit.analysis_file.AnalysisFile`."""
    m = a.metadata
    takes = a.takes()
    infos = [a.take_info(t) for t in takes]
    hist = a.history()
    lines = [
        f"analysis file  {a.path}",
        f"  format      visemecap.analysis v{a.format_version}, written by visemecap "
        f"{a.software_version}; updates: "
        + (", ".join(f"{h['stage']} ({h['utc']})" for h in hist[-4:]) or "none")
        + (f" and {len(hist) - 4} earlier" if len(hist) > 4 else ""),
        f"  raw session {m.raw_session_path} (id {m.raw_session_id})",
        f"  speaker     {m.speaker}  speed "
        f"{'mixed' if m.speed_spm is None else f'{m.speed_spm:g} spm'}  "
        f"{'SIMULATED' if m.simulated else 'recorded'}  face model {m.face_model}",
    ]
    kinds = Counter(i["kind"] for i in infos)
    frames = np.array([i["n_frames"] for i in infos])
    lines.append(
        f"  takes       {len(takes)}"
        + (": " + ", ".join(f"{v} {k}" for k, v in sorted(kinds.items())) if kinds else "")
    )
    if len(frames):
        lines.append(
            f"  frames      {frames.sum()} (per take min {frames.min()}, median "
            f"{int(np.median(frames))}, max {frames.max()})"
        )
    sources = Counter(s for t in takes for s in a.label_sources(t))
    lines.append(
        "  labels      "
        + (
            ", ".join(f"{sources[s]} takes {s}" for s in ("manual", "auto", "truth") if sources[s])
            or "none"
        )
    )
    n_truth = len(a.truth_takes())
    lines.append(
        f"  truth       {n_truth} takes"
        + (" (simulator ground truth, for checking only)" if n_truth else "")
    )
    lib = a.read_library()
    lines.append("  library     " + ("none" if lib is None else f"{len(lib)} top-level entries"))
    evals = a.evaluations()
    lines.append(
        f"  evaluation  {len(evals)} tables"
        + (": " + ", ".join(evals[:10]) if evals else "")
        + (f" and {len(evals) - 10} more" if len(evals) > 10 else "")
    )
    if list_takes:
        lines.append("  take_id  item  rep  speed  kind  frames  labels")
        for t, i in zip(takes, infos):
            lines.append(
                f"  {t}  {i['item']}  {i['repetition']}  {i['speed_spm']:g}  "
                f"{i['kind']}  {i['n_frames']}  {','.join(a.label_sources(t)) or '-'}"
            )
    return "\n".join(lines)

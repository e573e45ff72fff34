"""A text summary of an analysis file (what ``toolkit inspect`` prints)."""

from __future__ import annotations

from collections import Counter

import numpy as np

from visemecap.toolkit.analysis_file import AnalysisFile


def summarise_analysis(a: AnalysisFile, list_takes: bool = False) -> str:
    """Multi-line text summary of an open analysis file."""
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

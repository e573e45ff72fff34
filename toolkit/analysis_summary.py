"""A summary of an analysis file (what ``toolkit inspect`` prints): the figures as a dict
(:func:`analysis_summary`, printed as JSON by ``toolkit inspect --json``) and as text
(:func:`summarise_analysis`, drawn from the same dict)."""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np

from visemecap.toolkit.analysis_file import AnalysisFile


def analysis_summary(a: AnalysisFile, list_takes: bool = False) -> dict:
    """The figures of an open analysis file, JSON-ready: format, metadata, update history,
    takes by kind, frames per take, takes per label source, truth takes, library entries,
    evaluation tables, and with ``list_takes`` one record per take."""
    takes = a.takes()
    infos = [a.take_info(t) for t in takes]
    frames = [int(i["n_frames"]) for i in infos]
    sources = Counter(s for t in takes for s in a.label_sources(t))
    lib = a.read_library()
    out = {
        "file": str(a.path),
        "format": "visemecap.analysis",
        "format_version": a.format_version,
        "software_version": a.software_version,
        "history": a.history(),
        "metadata": dataclasses.asdict(a.metadata),
        "takes": len(takes),
        "kinds": dict(sorted(Counter(i["kind"] for i in infos).items())),
        "frames": None
        if not frames
        else {
            "total": int(np.sum(frames)),
            "min": int(np.min(frames)),
            "median": int(np.median(frames)),
            "max": int(np.max(frames)),
        },
        "labels": {s: sources[s] for s in ("manual", "auto", "truth")},
        "truth_takes": len(a.truth_takes()),
        "library_entries": None if lib is None else len(lib),
        "evaluations": a.evaluations(),
    }
    if list_takes:
        out["take_list"] = [
            {
                "take_id": t,
                "item": i["item"],
                "repetition": int(i["repetition"]),
                "speed_spm": float(i["speed_spm"]),
                "kind": i["kind"],
                "n_frames": int(i["n_frames"]),
                "labels": list(a.label_sources(t)),
            }
            for t, i in zip(takes, infos)
        ]
    return out


def summarise_analysis(a: AnalysisFile, list_takes: bool = False) -> str:
    """Multi-line text summary of an open analysis file."""
    d = analysis_summary(a, list_takes)
    m = d["metadata"]
    hist = d["history"]
    speed = "mixed" if m["speed_spm"] is None else f"{m['speed_spm']:g} spm"
    lines = [
        f"analysis file  {d['file']}",
        f"  format      visemecap.analysis v{d['format_version']}, written by visemecap "
        f"{d['software_version']}; updates: "
        + (", ".join(f"{h['stage']} ({h['utc']})" for h in hist[-4:]) or "none")
        + (f" and {len(hist) - 4} earlier" if len(hist) > 4 else ""),
        f"  raw session {m['raw_session_path']} (id {m['raw_session_id']})",
        f"  speaker     {m['speaker']}  speed {speed}  "
        f"{'SIMULATED' if m['simulated'] else 'recorded'}  face model {m['face_model']}",
    ]
    lines.append(
        f"  takes       {d['takes']}"
        + (": " + ", ".join(f"{v} {k}" for k, v in d["kinds"].items()) if d["kinds"] else "")
    )
    f = d["frames"]
    if f:
        lines.append(
            f"  frames      {f['total']} (per take min {f['min']}, median {f['median']}, "
            f"max {f['max']})"
        )
    lab = d["labels"]
    lines.append(
        "  labels      " + (", ".join(f"{n} takes {s}" for s, n in lab.items() if n) or "none")
    )
    n_truth = d["truth_takes"]
    lines.append(
        f"  truth       {n_truth} takes"
        + (" (simulator ground truth, for checking only)" if n_truth else "")
    )
    lib = d["library_entries"]
    lines.append("  library     " + ("none" if lib is None else f"{lib} top-level entries"))
    evals = d["evaluations"]
    lines.append(
        f"  evaluation  {len(evals)} tables"
        + (": " + ", ".join(evals[:10]) if evals else "")
        + (f" and {len(evals) - 10} more" if len(evals) > 10 else "")
    )
    if list_takes:
        lines.append("  take_id  item  rep  speed  kind  frames  labels")
        for t in d["take_list"]:
            lines.append(
                f"  {t['take_id']}  {t['item']}  {t['repetition']}  {t['speed_spm']:g}  "
                f"{t['kind']}  {t['n_frames']}  {','.join(t['labels']) or '-'}"
            )
    return "\n".join(lines)

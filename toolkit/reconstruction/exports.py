"""Exports of 3D markers: C3D (the motion-capture exchange format, via ezc3d) and CSV."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_c3d(path: Path | str, markers: np.ndarray, names: list[str], fps: float) -> Path:
    """Write markers (n_frames, n_markers, 3) mm to a C3D file (points as (4, n_markers,
    n_frames), NaN for missing, units "mm", rate ``fps``)."""
    import ezc3d

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    m = np.asarray(markers, float)
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(fps)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(names)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    pts = np.ones((4, m.shape[1], m.shape[0]))
    pts[:3] = np.transpose(m, (2, 1, 0))
    pts[3] = np.where(np.isfinite(m).all(axis=2).T, 1.0, np.nan)
    c3d["data"]["points"] = pts
    c3d.write(str(path))
    return path


MARKERS_HEADER = ["take_id", "time_s", "marker", "x_mm", "y_mm", "z_mm"]


def write_markers_csv(
    out, take_id: str, times_s: np.ndarray, markers: np.ndarray, names: list[str]
) -> None:
    """Rows ``take_id,time_s,marker,x_mm,y_mm,z_mm`` of one take to the text stream ``out``
    (no header; :data:`MARKERS_HEADER` is it). Samples not seen are left out."""
    m = np.asarray(markers, float)
    ok = np.isfinite(m).all(axis=2)
    frames, idx = np.nonzero(ok)
    lines = [
        f"{take_id},{times_s[f]:.9g},{names[j]},"
        f"{m[f, j, 0]:.4f},{m[f, j, 1]:.4f},{m[f, j, 2]:.4f}\n"
        for f, j in zip(frames.tolist(), idx.tolist())
    ]
    out.write("".join(lines))

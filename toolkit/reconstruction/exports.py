"""Exports of 3D markers: C3D (the motion-capture exchange format, via ezc3d) and CSV."""
from __future__ import annotations

import csv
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


def write_markers_csv(path: Path | str, rows) -> Path:
    """Rows of (take_id, time_s, marker, x, y, z) to CSV with a header; NaN written empty."""
    path = Path(path)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["take_id", "time_s", "marker", "x_mm", "y_mm", "z_mm"])
        for take_id, time_s, marker, x, y, z in rows:
            w.writerow([take_id, f"{time_s:.6f}", marker,
                        *("" if not np.isfinite(v) else f"{v:.4f}" for v in (x, y, z))])
    return path

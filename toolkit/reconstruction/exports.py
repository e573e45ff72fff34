"""Exports of 3D markers: C3D (the motion-capture exchange format, via ezc3d) and CSV."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class C3DEvent:
    """One C3D EVENT entry: ``label`` (e.g. a viseme), ``time_s`` from the first frame,
    ``description`` (e.g. "viseme instant (manual)")."""

    label: str
    time_s: float
    description: str = ""


#: residuals are stored in 8 bits times |POINT:SCALE| mm: 0.01 mm steps up to 2.55 mm, coarser
#: steps only when a residual is larger
_FINEST_RESIDUAL_MM = 0.01


def write_c3d(
    path: Path | str,
    markers: np.ndarray,
    names: list[str],
    fps: float,
    *,
    residual_mm: np.ndarray | None = None,
    events: list[C3DEvent] = (),
    axes: str = "",
    screen: tuple[str, str] = ("+X", "+Z"),
) -> Path:
    """Write markers to a C3D file (through ezc3d).

    Parameters
    ----------
    markers : (n_frames, n_markers, 3) mm, NaN = missing (stored as invalid, residual -1).
    names : the n_markers labels (POINT:LABELS).
    fps : POINT:RATE, Hz; frame 1 is at time 0.
    residual_mm : (n_frames, n_markers) each sample's residual, mm (0 = interpolated, the C3D
        convention); None writes 0 for every valid sample.
    events : EVENT entries (context "General").
    axes : a line saying what the axes are, written as VISEMECAP:AXES.
    screen : POINT:X_SCREEN and POINT:Y_SCREEN, the axes a viewer shows to the right and up.
    """
    import ezc3d

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    m = np.asarray(markers, float)
    valid = np.isfinite(m).all(axis=2)  # (n_frames, n_markers)
    res = np.zeros(valid.shape) if residual_mm is None else np.asarray(residual_mm, float)
    res = np.where(valid & np.isfinite(res), np.maximum(res, 0.0), -1.0)
    scale = max(_FINEST_RESIDUAL_MM, float(res.max(initial=0.0)) / 255.0)
    # on the file's grid, rounded to the nearest step (the writer truncates: hence + 0.5); a
    # measured residual is at least one step, since 0 means "interpolated"
    steps = np.where(res > 0, np.maximum(np.round(res / scale), 1), 0)
    res = np.where(res >= 0, (steps + 0.5) * scale, -1.0)
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(fps)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(names)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c3d["parameters"]["POINT"]["SCALE"]["value"] = [-scale]  # negative: float data
    c3d.add_parameter("POINT", "X_SCREEN", [screen[0]])
    c3d.add_parameter("POINT", "Y_SCREEN", [screen[1]])
    if axes:
        c3d.add_parameter("VISEMECAP", "AXES", [axes])
    pts = np.ones((4, m.shape[1], m.shape[0]))
    pts[:3] = np.transpose(m, (2, 1, 0))
    pts[3] = np.where(valid.T, 1.0, np.nan)
    c3d["data"]["points"] = pts
    c3d["data"]["meta_points"] = {"residuals": res.T[None]}
    for e in events:
        minutes, seconds = divmod(float(e.time_s), 60.0)
        c3d.add_event(
            [float(minutes), seconds], context="General", label=e.label, description=e.description
        )
    # ezc3d appends ".c3d" to any other name (e.g. a temporary file's): write that, rename
    written = path if path.suffix == ".c3d" else path.with_name(path.name + ".c3d")
    c3d.write(str(written))
    if written != path:
        os.replace(written, path)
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

"""Calibration results as file metadata, as a text report, and as a coverage image.

``result_metadata`` turns a :class:`~calibration.solve.CalibrationResult` into the
``[metadata]`` table of the camera-model file (docs/camera-model.md); ``text_report`` and
``coverage_png`` read that table back, so ``toolkit calibration report calib.toml`` needs
nothing but the file.
"""

from __future__ import annotations

import datetime as _dt
import math
from pathlib import Path
from typing import Any

import numpy as np

from visemecap.calibration.boards import Board
from visemecap.calibration.model import StereoRig, rotation_angle_deg
from visemecap.calibration.solve import CalibrationResult

ERROR_METRIC = (
    "RMS of reprojection residuals (Euclidean distance per corner, px) over every corner "
    "of every used view"
)
COVERAGE_CELL_PX = 16


def coverage_grid(
    points: np.ndarray, size: tuple[int, int], cell_px: int = COVERAGE_CELL_PX
) -> np.ndarray:
    """Counts of corners per ``cell_px`` square cell: (ceil(h/cell), ceil(w/cell)) int."""
    w, h = size
    grid = np.zeros((math.ceil(h / cell_px), math.ceil(w / cell_px)), dtype=np.int64)
    if len(points):
        c = np.clip(
            ((points + 0.5) // cell_px).astype(int), 0, [grid.shape[1] - 1, grid.shape[0] - 1]
        )
        np.add.at(grid, (c[:, 1], c[:, 0]), 1)
    return grid


def result_metadata(
    result: CalibrationResult, board: Board, input_description: str, software_version: str = ""
) -> dict[str, Any]:
    """The ``[metadata]`` table for a calibration result."""
    used = sum(all(r.used) for r in result.views)
    failed = sum(not any(r.used) for r in result.views)
    meta: dict[str, Any] = {
        "rms_reprojection_error_px": round(result.rms_px, 5),
        "stereo_rms_reprojection_error_px": round(result.stereo_rms_px, 5),
        "error_metric": ERROR_METRIC,
        "board": str(board.path),
        "board_type": board.type,
        "board_definition": dict(board.definition),
        "date": _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z"),
        "software_version": software_version,
        "method": result.method,
        "input": input_description,
        "views_total": len(result.views),
        "views_used": used,
        "views_partly_used": len(result.views) - used - failed,
        "views_failed_or_rejected": failed,
        "views": [r.as_dict() for r in result.views],
        "coverage": {"cell_px": COVERAGE_CELL_PX},
    }
    if result.refined_rms_px is not None:
        meta["refined_rms_reprojection_error_px"] = round(result.refined_rms_px, 5)
    for cam, pts in zip(result.rig.cameras, result.coverage):
        meta["coverage"][cam.name] = coverage_grid(pts, cam.size).tolist()
    return meta


def text_report(rig: StereoRig, path: str | Path = "") -> str:
    """A plain-text summary: per-camera intrinsics and errors, the pair's geometry, and one
    line per view (used or why not)."""
    m = rig.metadata
    lines = [f"camera model {path}".rstrip(), ""]
    if "rms_reprojection_error_px" in m:
        lines.append(
            f"RMS reprojection error: {m['rms_reprojection_error_px']:.3f} px "
            f"({m.get('error_metric', 'RMS of reprojection residuals, px')})"
        )
    for k in ("stereo_rms_reprojection_error_px", "refined_rms_reprojection_error_px"):
        if k in m:
            lines.append(f"{k.replace('_', ' ').replace(' px', '')}: {m[k]:.3f} px")
    for k in ("board", "date", "method", "input"):
        if k in m:
            lines.append(f"{k}: {m[k]}")
    lines.append("")
    for cam in rig.cameras:
        K = cam.matrix
        e = cam.extra
        err = e.get("rms_reprojection_error_px")
        lines.append(
            f"camera {cam.name}: {cam.size[0]}x{cam.size[1]} px, {cam.model}, "
            f"fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} "
            f"cx {K[0, 2]:.2f} cy {K[1, 2]:.2f} px"
            + (f", RMS {err:.3f} px" if isinstance(err, (int, float)) else "")
        )
        lines.append(
            f"  distortions {np.array2string(cam.distortions, precision=5, separator=', ')}"
        )
        lines.append(f"  centre {np.array2string(cam.center_mm, precision=2, separator=', ')} mm")
    if len(rig.cameras) >= 2:
        R, t = rig.relative_pose(0, 1)
        lines.append(
            f"baseline {rig.baseline_mm(0, 1):.3f} mm, "
            f"relative rotation {rotation_angle_deg(R):.3f} deg, "
            f"translation {np.array2string(t, precision=3, separator=', ')} mm"
        )
    views = m.get("views", [])
    if views:
        names = [c.name for c in rig.cameras]
        lines += [
            "",
            f"views: {m.get('views_used', '?')} used in both cameras, "
            f"{m.get('views_partly_used', 0)} in one, "
            f"{m.get('views_failed_or_rejected', '?')} failed or rejected",
            f"{'view':>4}  {'corners':>9}  {'common':>6}  {'stereo':>6}  "
            + "  ".join(f"{n + ' px':>9}" for n in names)
            + "  source / reason",
        ]
        for v in views:
            rms_s = "  ".join(
                f"{r:9.3f}" if r is not None and r >= 0 else f"{'-':>9}"
                for r in v.get("rms_px", [])
            )
            corners = "/".join(str(c) for c in v.get("corners", []))
            reasons = [f"{n}: {r}" for n, r in zip(names, v.get("reason", [])) if r]
            src = v.get("source", [""])
            lines.append(
                f"{v['index']:>4}  {corners:>9}  {v.get('common', 0):>6}  "
                f"{'yes' if v.get('stereo') else 'no':>6}  {rms_s}  {src[0] if src else ''}"
                + (f"  [{'; '.join(reasons)}]" if reasons else "")
            )
    return "\n".join(lines) + "\n"


def coverage_png(rig: StereoRig, out: str | Path) -> Path:
    """Write a PNG with one panel per camera showing how many corners were seen in each
    ``cell_px`` cell of its image (white = none)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cov = rig.metadata.get("coverage", {})
    cell = int(cov.get("cell_px", COVERAGE_CELL_PX))
    fig, axes = plt.subplots(
        1, len(rig.cameras), figsize=(5.2 * len(rig.cameras), 4.2), squeeze=False
    )
    for ax, cam in zip(axes[0], rig.cameras):
        w, h = cam.size
        grid = np.asarray(
            cov.get(cam.name, np.zeros((math.ceil(h / cell), math.ceil(w / cell)))), dtype=float
        )
        shown = np.ma.masked_equal(grid, 0)
        im = ax.imshow(
            shown,
            extent=(-0.5, grid.shape[1] * cell - 0.5, grid.shape[0] * cell - 0.5, -0.5),
            cmap="viridis",
            interpolation="nearest",
        )
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(h - 0.5, -0.5)
        empty = float((grid == 0).mean() * 100)
        ax.set_title(
            f"{cam.name}: corners per {cell}px cell ({empty:.0f}% of cells empty)", fontsize=9
        )
        ax.set_xlabel("x (px)")
        ax.set_ylabel("y (px)")
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out

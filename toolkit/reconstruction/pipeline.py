"""The reconstruction chain for one session: 2D tracks of two cameras -> PC curves per take.

Stages (each a function of its own module): temporal alignment, triangulation with rejection,
cleaning, head-motion removal, mapping onto the face model. This module only chains them; it
does no file I/O (``toolkit reconstruct`` reads the raw session and writes the analysis file).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from visemecap.calibration.model import StereoRig
from visemecap.errors import InputError
from visemecap.face_model import FaceModel
from visemecap.frame_rate import NOMINAL_FPS
from visemecap.toolkit.reconstruction.cleaning import clean
from visemecap.toolkit.reconstruction.head import align_head
from visemecap.toolkit.reconstruction.mapping import FaceMapping
from visemecap.toolkit.reconstruction.temporal import common_clock_ns, resample_tracks
from visemecap.toolkit.reconstruction.triangulation import triangulate_pair


@dataclass(frozen=True)
class ReconstructionSettings:
    max_reprojection_px: float = 2.0  # RMS over both views; above it a point is rejected
    max_gap_frames: int = 10  # gaps up to this long are filled by interpolation
    spike_mm: float = 3.0  # a sample this far from its running median is a spike
    lowpass_hz: float | None = None  # zero-phase Butterworth cut-off; None = no filtering
    resample_max_gap_frames: float = 1.5  # never interpolate camera 1 across a longer gap
    mapping: str = "lsq"  # see toolkit.reconstruction.mapping


@dataclass
class CameraTracks:
    """One camera's 2D data for a take: ``host_ns`` (n,), ``markers2d`` (n, n_markers, 2) px in
    the session's marker order (NaN = not seen), ``latency_ns`` from the LED sync check."""

    host_ns: np.ndarray
    markers2d: np.ndarray
    latency_ns: float | None = None
    nominal_fps: float = NOMINAL_FPS


@dataclass
class Points3D:
    """Triangulated and cleaned markers of a take on camera 0's frame times."""

    times_ns: np.ndarray  # (n,) common clock (latency-corrected host ns)
    points: np.ndarray  # (n, n_markers, 3) mm world, NaN = missing
    missing: np.ndarray  # (n, n_markers) still missing after cleaning
    quality: dict = field(default_factory=dict)
    residual_mm: np.ndarray | None = None  # (n, n_markers), see :func:`residual_mm`


@dataclass
class TakeResult:
    times_ns: np.ndarray  # (n,)
    markers3d: np.ndarray  # (n, n_markers, 3) mm, head-aligned (reference head frame)
    head_pose: np.ndarray  # (n, 4, 4) world -> reference head frame
    pcs: np.ndarray  # (n, 7) mm
    quality: dict
    residual_mm: np.ndarray | None = None  # (n, n_markers) mm, see :func:`residual_mm`


def triangulate_take(
    rig: StereoRig,
    cams: tuple[CameraTracks, CameraTracks],
    settings: ReconstructionSettings,
    fps: float | None = None,
) -> Points3D:
    """Resample camera 1 at camera 0's instants, triangulate, reject, clean."""
    c0, c1 = cams
    if len(c0.host_ns) == 0 or len(c1.host_ns) == 0:
        which = "0" if len(c0.host_ns) == 0 else "1"
        raise InputError(f"camera {which} recorded no frames in this take")
    t0 = common_clock_ns(c0.host_ns, c0.latency_ns)
    t1 = common_clock_ns(c1.host_ns, c1.latency_ns)
    fps = fps or c0.nominal_fps
    px1 = resample_tracks(t1, c1.markers2d, t0, settings.resample_max_gap_frames / c1.nominal_fps)
    tri = triangulate_pair(rig, c0.markers2d, px1, settings.max_reprojection_px)
    seen0 = np.isfinite(c0.markers2d).all(axis=2)
    seen1 = np.isfinite(px1).all(axis=2)
    points, missing, report = clean(
        tri.points, fps, settings.max_gap_frames, settings.spike_mm, settings.lowpass_hz
    )
    residual = residual_mm(rig, tri.points, tri.reprojection_px, points)
    finite_err = tri.reprojection_px[np.isfinite(tri.reprojection_px)]
    quality = {
        "frames": int(len(t0)),
        "points_seen_by_both": int((seen0 & seen1).sum()),
        "points_seen_by_one": int((seen0 ^ seen1).sum()),
        "points_rejected_reprojection": int(tri.rejected.sum()),
        "reprojection_px_median": float(np.median(finite_err)) if finite_err.size else None,
        "cleaning": asdict(report),
    }
    return Points3D(t0, points, missing, quality, residual)


def residual_mm(
    rig: StereoRig, triangulated: np.ndarray, reprojection_px: np.ndarray, cleaned: np.ndarray
) -> np.ndarray:
    """Each cleaned point's triangulation residual in mm, as motion-capture files carry it.

    The RMS reprojection error (px, over both views) times the size of one pixel at the point's
    depth, averaged over the two cameras (depth / focal length): the distance in mm that the
    error spans at the face. 0 where cleaning filled the sample (no measurement of its own, the
    C3D convention for interpolated points), NaN where the point is missing.

    Parameters
    ----------
    triangulated : (n, m, 3) mm world, the triangulation (NaN = rejected or unseen).
    reprojection_px : (n, m) its RMS reprojection error, px.
    cleaned : (n, m, 3) mm world after cleaning (gaps filled, spikes replaced).
    """
    pts = np.asarray(triangulated, float)
    mm_per_px = np.zeros(pts.shape[:-1])
    for cam in (rig[0], rig[1]):
        focal = 0.5 * (cam.matrix[0, 0] + cam.matrix[1, 1])
        mm_per_px += 0.5 * cam.to_camera(pts)[..., 2] / focal
    measured = np.isfinite(pts).all(axis=-1)
    out = np.where(measured, np.asarray(reprojection_px, float) * mm_per_px, 0.0)
    out[~np.isfinite(cleaned).all(axis=-1)] = np.nan
    return out


@dataclass
class HeadReference:
    """The session's reference head frame and the speaker's neutral face in it."""

    rigid: np.ndarray  # (n_rigid, 3) mm
    neutral_mesh_markers: np.ndarray  # (n_mesh, 3) mm


def head_reference(
    points: np.ndarray, rigid_idx: np.ndarray, mesh_idx: np.ndarray
) -> HeadReference:
    """From frames of the speaker at rest (n, n_markers, 3) world: align every frame to the
    first complete one, then average. Raises InputError when no frame shows every marker."""
    complete = np.isfinite(points).all(axis=(1, 2))
    if not complete.any():
        raise InputError(
            "no frame of the neutral reference shows every marker; record a "
            "NEUTRAL take with all markers visible"
        )
    first = points[np.argmax(complete), rigid_idx]
    al = align_head(points[complete], rigid_idx, first)
    # The mean over all rest frames, so the reference is not one noisy frame.
    return HeadReference(
        al.aligned[:, rigid_idx].mean(axis=0), al.aligned[:, mesh_idx].mean(axis=0)
    )


def marker_indices(session_names: list[str], model: FaceModel) -> tuple[np.ndarray, np.ndarray]:
    """Indices (in the session's marker order) of the model's mesh markers and rigid markers."""
    pos = {n: i for i, n in enumerate(session_names)}
    missing = [n for n in model.marker_names if n not in pos]
    if missing:
        raise InputError(
            f"the session's markers lack {', '.join(missing[:5])}"
            f"{' ...' if len(missing) > 5 else ''} of face model '{model.name}'; "
            f"reconstruct with the face model the rig tracked against"
        )
    mesh = np.array([pos[n] for n in model.marker_names[: model.n_mesh_markers]])
    rigid = np.array([pos[n] for n in model.rigid_marker_names])
    return mesh, rigid


def map_take(
    points: Points3D,
    reference: HeadReference,
    mapping: FaceMapping,
    mesh_idx: np.ndarray,
    rigid_idx: np.ndarray,
) -> TakeResult:
    """Head alignment and PC mapping of one take's cleaned points."""
    al = align_head(points.points, rigid_idx, reference.rigid)
    pcs = mapping.pcs(al.aligned[:, mesh_idx])
    q = dict(points.quality)
    res = al.residual_mm[np.isfinite(al.residual_mm)]
    q.update(
        {
            "frames_without_head_alignment": int((~al.aligned_ok).sum()),
            "head_residual_mm_median": float(np.median(res)) if res.size else None,
            "frames_without_pcs": int((~np.isfinite(pcs).all(axis=1)).sum()),
            "mapping": mapping.method,
        }
    )
    return TakeResult(points.times_ns, al.aligned, al.pose, pcs, q, points.residual_mm)

"""Labelling detections to the face model's marker layout from a reference frame.

The template is the layout as the camera should see it (the face model's markers projected
through the camera model at the reference head pose). It is aligned to the reference frame's
detections by alternating optimal one-to-one assignment and a least-squares affine fit
(ICP with Hungarian matching), started from several rotations so a tilted head still labels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from visemecap.errors import InputError


@dataclass
class LayoutMatch:
    """Labelled reference frame.

    Attributes
    ----------
    xy : (n_markers, 2) float64
        Detected position of each layout marker, NaN where none matched.
    detection_index : (n_markers,) int64
        Index into the detections, -1 where none matched.
    transform : (2, 3) float64
        Affine map from template px to image px.
    rms_px : float
        RMS distance between matched detections and the mapped template.
    n_matched : int
    """

    xy: np.ndarray
    detection_index: np.ndarray
    transform: np.ndarray
    rms_px: float
    n_matched: int


def template_from_points(points, camera) -> np.ndarray:
    """Project layout points ``(n_markers, 3)`` mm through a camera (``.project``) to px."""
    return np.asarray(camera.project(np.asarray(points, dtype=np.float64)), dtype=np.float64)


def _fit_affine(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    a = np.hstack([src, np.ones((len(src), 1))])
    sol, *_ = np.linalg.lstsq(a, dst, rcond=None)
    return sol.T


def _apply(t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ t[:, :2].T + t[:, 2]


def _match(mapped: np.ndarray, det: np.ndarray, gate: float):
    """Optimal one-to-one pairs closer than ``gate``. Pairs beyond it all cost the same
    large amount, so a missing marker stays unmatched instead of pushing a chain of its
    neighbours one place along."""
    dist = np.linalg.norm(mapped[:, None] - det[None], axis=2)
    rows, cols = linear_sum_assignment(np.where(dist <= gate, dist, 1e6))
    ok = dist[rows, cols] <= gate
    return rows[ok], cols[ok], dist[rows[ok], cols[ok]]


def label_reference(
    detections_xy,
    template_xy,
    *,
    gate_px: float | None = None,
    min_fraction: float = 0.6,
    iterations: int = 30,
    anchored: bool = False,
) -> LayoutMatch:
    """Assign each template marker to a detection of the reference frame.

    Parameters
    ----------
    detections_xy : (n_det, 2)
        Blobs found in the reference frame (extra blobs and missing markers are allowed).
    template_xy : (n_markers, 2)
        Expected layout in px.
    gate_px : float, optional
        Largest accepted residual after alignment; default half the median nearest-
        neighbour spacing of the template.
    min_fraction : float
        Fewer matched markers than this fraction of the layout is an error.
    anchored : bool
        The template is where the markers were in this camera's image (a layout made from
        a reference frame): the fit starts from it as it is, and only when that fails from
        the detections' centroid and spread (which clutter in the frame would mislead).

    Raises
    ------
    InputError
        Too few markers matched (wrong layout, camera not looking at the face).
    """
    det = np.asarray(detections_xy, dtype=np.float64).reshape(-1, 2)
    tpl = np.asarray(template_xy, dtype=np.float64)
    n = len(tpl)
    dd = np.linalg.norm(tpl[:, None] - tpl[None], axis=2)
    np.fill_diagonal(dd, np.inf)
    spacing = float(np.median(dd.min(axis=1)))
    gate = gate_px if gate_px is not None else 0.5 * spacing
    if len(det) < min_fraction * n:
        raise InputError(
            f"reference frame has {len(det)} blobs for a layout of {n} markers; check the "
            "camera sees the whole face and the markers are lit"
        )
    best = None
    c_t, c_d = tpl.mean(axis=0), det.mean(axis=0)
    scale = np.sqrt(((det - c_d) ** 2).sum(1).mean() / max(((tpl - c_t) ** 2).sum(1).mean(), 1e-9))
    starts = []
    if anchored:
        starts.append(np.hstack([np.eye(2), np.zeros((2, 1))]))
    for angle in np.deg2rad([0, -15, 15, -30, 30]):
        c, s = np.cos(angle), np.sin(angle)
        r = scale * np.array([[c, -s], [s, c]])
        starts.append(np.hstack([r, (c_d - r @ c_t)[:, None]]))
    for i_start, t in enumerate(starts):
        if anchored and i_start == 1 and best[0][0] >= min_fraction * n:
            break  # the layout's own positions labelled the frame: clutter cannot do better
        g = 3 * spacing  # coarse first, tightening to the final gate
        previous = None
        for _ in range(iterations):
            rows, cols, _ = _match(_apply(t, tpl), det, g)
            if len(rows) < 3:
                break
            pairs = (g, rows.tobytes(), cols.tobytes())
            if pairs == previous:  # converged: same pairs at the final gate
                break
            previous = pairs
            t = _fit_affine(tpl[rows], det[cols])
            g = max(gate, 0.7 * g)
        rows, cols, d = _match(_apply(t, tpl), det, gate)
        score = (len(rows), -np.sqrt(np.mean(d**2)) if len(d) else -np.inf)
        if best is None or score > best[0]:
            best = (score, t, rows, cols)
        if len(rows) == min(n, len(det)) and -score[1] < 0.1 * spacing:
            break  # every marker matched tightly: no need to try other start rotations
    (n_ok, neg_rms), t, rows, cols = best
    if n_ok < min_fraction * n:
        raise InputError(
            f"only {n_ok} of {n} layout markers matched the reference frame (need "
            f"{int(np.ceil(min_fraction * n))}); choose a frame with a neutral, frontal face"
        )
    xy = np.full((n, 2), np.nan)
    idx = np.full(n, -1, dtype=np.int64)
    xy[rows] = det[cols]
    idx[rows] = cols
    return LayoutMatch(xy, idx, t, float(-neg_rms), int(n_ok))


def refine_with_depth(
    detections_xy, template_xy, points_3d, match: LayoutMatch, *, iterations: int = 10
) -> LayoutMatch:
    """Refine a 2D labelling with the layout's depth: an affine camera (``x = A X + t``, a
    2 x 4 map from the 3D layout, i.e. weak perspective at any view angle) fitted to the
    matched pairs, then matched again, until the pairs stop changing. A frontal 2D template
    misplaces markers that stand out of the face (nose) when the camera looks from the side;
    this fit does not.

    Parameters
    ----------
    detections_xy : (n_det, 2)
    template_xy : (n_markers, 2)
        The 2D template ``match`` was made with (sets the gate, as in :func:`label_reference`).
    points_3d : (n_markers, 3)
        The layout in 3D (any unit).
    match : LayoutMatch
        A first labelling (at least 4 markers matched).
    """
    det = np.asarray(detections_xy, dtype=np.float64).reshape(-1, 2)
    pts = np.asarray(points_3d, dtype=np.float64)
    tpl = np.asarray(template_xy, dtype=np.float64)
    dd = np.linalg.norm(tpl[:, None] - tpl[None], axis=2)
    np.fill_diagonal(dd, np.inf)
    # the gate in image px: half the mapped template's median spacing
    scale = np.sqrt(abs(np.linalg.det(match.transform[:, :2])))
    gate = 0.5 * float(np.median(dd.min(axis=1))) * scale
    rows = np.nonzero(match.detection_index >= 0)[0]
    cols = match.detection_index[rows]
    d = np.linalg.norm(match.xy[rows] - det[cols], axis=1)
    for _ in range(iterations):
        if len(rows) < 4:
            return match
        a = _fit_affine(pts[rows], det[cols])
        r2, c2, d = _match(pts @ a[:, :3].T + a[:, 3], det, gate)
        if np.array_equal(r2, rows) and np.array_equal(c2, cols):
            break
        rows, cols = r2, c2
    if len(rows) < match.n_matched:
        return match  # the 3D fit explains fewer markers: keep the 2D labelling
    n = len(tpl)
    xy = np.full((n, 2), np.nan)
    idx = np.full(n, -1, dtype=np.int64)
    xy[rows] = det[cols]
    idx[rows] = cols
    return LayoutMatch(
        xy, idx, _fit_affine(tpl[rows], det[cols]), float(np.sqrt(np.mean(d**2))), len(rows)
    )

"""Head-motion removal: rigid alignment (Kabsch) of every frame to a reference head pose using
the markers on rigid parts of the head."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_RIGID = 3  # a rigid transform needs three non-collinear points


@dataclass
class HeadAlignment:
    """``aligned`` (n_frames, n_markers, 3) mm in the reference head frame (NaN where the frame
    could not be aligned); ``pose`` (n_frames, 4, 4) world -> reference transforms (NaN when
    unaligned); ``residual_mm`` (n_frames,) RMS distance of the rigid markers from the
    reference after alignment (how rigid the "rigid" markers were); ``aligned_ok`` (n_frames,)."""

    aligned: np.ndarray
    pose: np.ndarray
    residual_mm: np.ndarray
    aligned_ok: np.ndarray


def kabsch(points: np.ndarray, reference: np.ndarray, weights: np.ndarray | None = None):
    """Rigid transforms taking ``points`` onto ``reference`` in least squares, for a batch.

    Parameters
    ----------
    points : (n, k, 3) per-frame points; reference : (k, 3); weights : (n, k) in {0, 1} (which
        points each frame has; NaN points must have weight 0).

    Returns
    -------
    R (n, 3, 3), t (n, 3) with ``R @ p + t ≈ reference``.
    """
    p = np.nan_to_num(np.asarray(points, float))
    w = np.ones(p.shape[:2]) if weights is None else np.asarray(weights, float)
    wsum = np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    cp = (w[..., None] * p).sum(axis=1) / wsum
    cr = (w @ reference) / wsum
    h = np.einsum("nk,nki,nkj->nij", w, p - cp[:, None], reference[None] - cr[:, None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.transpose(vt, (0, 2, 1)) @ np.transpose(u, (0, 2, 1))))
    fix = np.ones((len(p), 3))
    fix[:, 2] = d  # no reflections
    r = np.transpose(vt, (0, 2, 1)) @ (fix[:, :, None] * np.transpose(u, (0, 2, 1)))
    t = cr - np.einsum("nij,nj->ni", r, cp)
    return r, t


def align_head(markers: np.ndarray, rigid: np.ndarray, reference: np.ndarray) -> HeadAlignment:
    """Align every frame's markers to the reference head pose.

    Parameters
    ----------
    markers : (n_frames, n_markers, 3) mm world, NaN where missing.
    rigid : (n_rigid,) indices of the rigid-head markers within ``markers``.
    reference : (n_rigid, 3) mm, the rigid markers' reference positions (the reference head frame).
    """
    m = np.asarray(markers, float)
    rig = m[:, rigid]
    seen = np.isfinite(rig).all(axis=2)
    ok = seen.sum(axis=1) >= MIN_RIGID
    r, t = kabsch(rig, reference, seen.astype(float))
    aligned = np.einsum("nij,nmj->nmi", r, m) + t[:, None]
    res = np.linalg.norm(np.einsum("nij,nmj->nmi", r, rig) + t[:, None] - reference, axis=2)
    with np.errstate(invalid="ignore"):
        residual = np.sqrt(np.nansum(np.where(seen, res, 0) ** 2, 1) / np.maximum(seen.sum(1), 1))
    pose = np.zeros((len(m), 4, 4))
    pose[:, :3, :3] = r
    pose[:, :3, 3] = t
    pose[:, 3, 3] = 1
    aligned[~ok] = np.nan
    pose[~ok] = np.nan
    residual[~ok] = np.nan
    return HeadAlignment(aligned, pose, residual, ok)

"""Mapping a speaker's markers onto the face model and its 7 PCs (the paper's "mapped 3D
data", after Sanchez et al. 2003).

1. A radial-basis-function map (thin-plate spline with an affine part,
   ``scipy.interpolate.RBFInterpolator``) from the speaker's neutral markers to the model's
   marker vertices carries every frame's markers into the model's space (it absorbs the size and
   placement of the speaker's face).
2. PC coefficients from the mapped markers, by one of two methods:

   - ``lsq`` (default): the coefficients whose PCA reconstruction best fits the mapped markers
     in least squares (frames with missing markers use the markers they have, given at least
     8 of them). On the simulator this is ~10x closer to the truth than ``mesh``.
   - ``mesh`` (the paper's literal procedure): the marker displacements are spread over the
     whole mesh by a second thin-plate interpolation, and the deformed mesh is projected onto
     the PCs. The spreading fills the unmarked regions smoothly but wrongly, which biases the
     minor PCs.

Both are linear in the mapped markers and cost a matrix product (or a batched 7x7 solve) per
frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import RBFInterpolator

from visemecap.face_model import N_PCS, FaceModel


@dataclass
class FaceMapping:
    """A fitted speaker -> model mapping. Use :meth:`fit`, then :meth:`pcs`."""

    model: FaceModel
    speaker_neutral: np.ndarray  # (n_mesh_markers, 3) mm, head frame
    _to_model: RBFInterpolator
    _pc_neutral: np.ndarray  # (7,)
    _disp_to_pcs: np.ndarray  # (n_mesh_markers * 3, 7)
    smoothing: float
    method: str = "lsq"

    METHODS = ("lsq", "mesh")
    MIN_MARKERS_LSQ = 8

    @classmethod
    def fit(
        cls,
        model: FaceModel,
        speaker_neutral: np.ndarray,
        smoothing: float = 0.0,
        method: str = "lsq",
    ) -> FaceMapping:
        """``speaker_neutral``: (n_mesh_markers, 3) the speaker's mesh markers at rest, head
        frame, mm (e.g. the mean over the static NEUTRAL take); ``method``: ``lsq`` or ``mesh``."""
        if method not in cls.METHODS:
            raise ValueError(f"mapping method must be one of {cls.METHODS}, got {method!r}")
        speaker_neutral = np.asarray(speaker_neutral, float)
        if (
            speaker_neutral.shape != (model.n_mesh_markers, 3)
            or not np.isfinite(speaker_neutral).all()
        ):
            raise ValueError(f"speaker_neutral must be a finite ({model.n_mesh_markers}, 3) array")
        model_markers = model.neutral[model.marker_vertices]
        to_model = RBFInterpolator(
            speaker_neutral,
            model_markers,
            kernel="thin_plate_spline",
            degree=1,
            smoothing=smoothing,
        )
        # Interpolation weights of each marker's displacement at every vertex: (n_v, n_m).
        spread = RBFInterpolator(
            model_markers, np.eye(model.n_mesh_markers), kernel="thin_plate_spline", degree=1
        )(model.neutral)
        n_v, n_m = spread.shape
        # vertex displacement (n_v, 3) = spread @ D (n_m, 3); PCs = vec(disp) @ pcs.T / sqrt(n_v)
        basis = model.pcs.reshape(7, n_v, 3) / np.sqrt(n_v)
        disp_to_pcs = np.einsum("vm,cvk->mkc", spread, basis).reshape(n_m * 3, N_PCS)
        pc_neutral = model.project(model.neutral)
        return cls(model, speaker_neutral, to_model, pc_neutral, disp_to_pcs, smoothing, method)

    def model_markers(self, markers: np.ndarray) -> np.ndarray:
        """Speaker mesh markers (..., n_mesh_markers, 3), head frame -> model space (NaN kept)."""
        m = np.asarray(markers, float)
        flat = m.reshape(-1, 3)
        out = np.full_like(flat, np.nan)
        ok = np.isfinite(flat).all(axis=1)
        if ok.any():
            out[ok] = self._to_model(flat[ok])
        return out.reshape(m.shape)

    def pcs(self, markers: np.ndarray) -> np.ndarray:
        """PC curves (n_frames, N_PCS) mm from head-aligned speaker mesh markers
        (n_frames, n_mesh_markers, 3). ``mesh``: NaN for frames with any marker missing;
        ``lsq``: NaN for frames with fewer than 8 markers."""
        mapped = self.model_markers(markers)
        if self.method == "mesh":
            disp = mapped - self.model.neutral[self.model.marker_vertices]
            return self._pc_neutral + disp.reshape(len(disp), -1) @ self._disp_to_pcs
        m = self.model
        cols = (m.marker_vertices[:, None] * 3 + np.arange(3)).ravel()
        basis = np.sqrt(m.n_vertices) * m.pcs[:, cols]  # (7, 3 n_m): marker coords per unit PC
        y = mapped.reshape(len(mapped), -1) - m.pc_mean[cols]
        w = np.isfinite(y).astype(float)
        y = np.nan_to_num(y)
        # Weighted normal equations per frame: (B W B^T) c = B W y
        lhs = np.einsum("ci,ni,di->ncd", basis, w, basis)
        rhs = np.einsum("ci,ni->nc", basis, w * y)
        enough = w.reshape(len(w), -1, 3).all(axis=2).sum(axis=1) >= self.MIN_MARKERS_LSQ
        out = np.full((len(y), N_PCS), np.nan)
        if enough.any():
            out[enough] = np.linalg.solve(lhs[enough], rhs[enough][..., None])[..., 0]
        return out

"""The head-fixed, Z-up frame of exported markers (what Blender, Maya, Vicon Nexus or Mokka
expect), and fitting it to reconstructed markers.

Reconstructed markers are aligned to the session's reference head but keep camera 0's axes (x
right in the image, y down, z away from the camera, the face ~600 mm along +z). The face model's
head frame is anatomical (x the speaker's left, y up, z forward, mm). Exports use that frame
turned Z-up:

====  ========================  ==========================
axis  direction                 face-model axis
====  ========================  ==========================
X     the speaker's left        +x
Y     backwards (out the nape)  -z (so the face looks -Y)
Z     up                        +y
====  ========================  ==========================

right-handed, mm, origin the face model's head origin. Blender's front view (looking along +Y
with Z up) then shows the face from the front.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from visemecap.errors import InputError
from visemecap.face_model import FaceModel
from visemecap.toolkit.reconstruction.head import MIN_RIGID, kabsch

#: (3, 3) rotation from the face model's head frame (x left, y up, z forward) to the Z-up frame
MODEL_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

#: one line naming the axes, written into exported files
Z_UP_AXES = "head-fixed: X speaker's left, Y backwards (face looks -Y), Z up; mm"
CAMERA_AXES = "camera 0 at the reference head pose: X image right, Y image down, Z away; mm"


@dataclass(frozen=True)
class HeadFrame:
    """A rigid transform ``p_out = rotation @ p + translation`` (mm) into an export frame,
    with ``axes`` saying which."""

    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)
    axes: str
    screen: tuple[str, str] = ("+X", "+Z")  # the axes a viewer shows to the right and up

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) mm -> (..., 3) mm; NaN stays NaN."""
        return np.asarray(points, float) @ self.rotation.T + self.translation


CAMERA_FRAME = HeadFrame(np.eye(3), np.zeros(3), CAMERA_AXES, ("+X", "-Y"))
MODEL_FRAME = HeadFrame(MODEL_TO_Z_UP, np.zeros(3), Z_UP_AXES)  # for face-model coordinates


def fit_head_frame(markers: np.ndarray, names, model: FaceModel) -> HeadFrame:
    """The Z-up head frame of reconstructed markers, from their rigid-head markers.

    Parameters
    ----------
    markers : (n_frames, n_markers, 3) mm, head-aligned (the reference head frame), NaN = missing.
    names : the n_markers names.
    model : the face model the markers were tracked against; its rigid markers' positions
        (forehead, nose bridge) define the head's axes.

    The per-marker median over the frames of each rigid marker (they barely move once aligned)
    is fitted onto the model's rigid points by a least-squares rigid transform (Kabsch, no
    scaling, so a speaker's head size is kept), then turned Z-up.

    Raises
    ------
    InputError
        fewer than 3 of the model's rigid markers are present.
    """
    pos = {n: i for i, n in enumerate(names)}
    pairs = [(pos[n], j) for j, n in enumerate(model.rigid_marker_names) if n in pos]
    m = np.asarray(markers, float)
    seen = [(i, j) for i, j in pairs if np.isfinite(m[:, i]).all(axis=1).any()]
    if len(seen) < MIN_RIGID:
        raise InputError(
            f"only {len(seen)} of face model '{model.name}''s rigid markers "
            f"({', '.join(model.rigid_marker_names)}) were reconstructed; the head-fixed frame "
            f"needs {MIN_RIGID} (export with --frame camera instead)"
        )
    idx = np.array([i for i, _ in seen])
    ref = model.rigid_points[[j for _, j in seen]]
    rigid = np.nanmedian(m[:, idx], axis=0)  # (k, 3)
    r, t = kabsch(rigid[None], ref)
    return HeadFrame(MODEL_TO_Z_UP @ r[0], MODEL_TO_Z_UP @ t[0], Z_UP_AXES)

"""The default face: a parametric lower-face mesh driven by eight articulatory parameters.

It generates the shipped face model (mesh, marker layout, 17 poses) and gives the synthetic
speaker a fast, exact map from articulation to mesh, markers and PC coefficients.

Coordinates are head-fixed millimetres: x to the speaker's left, y up, z forward (out of the
face); the origin is at the base of the nose. The mouth centre is near (0, -42, 0).

Articulatory parameters, in this order (``PARAMS``):

=================  =====  ===========================================================
jaw                deg    jaw opening: rotation of the lower face about the jaw axis
lip_open           mm     extra lip separation (negative: lips pressed together)
spread             mm     lip corners pulled outwards (negative: narrowed)
round              mm     lip protrusion with narrowing of the corners
tuck               mm     lower lip raised and drawn back under the upper teeth (/f/)
upper_raise        mm     upper lip raised
puff               mm     cheeks pushed outwards
corner_raise       mm     lip corners raised (smile)
=================  =====  ===========================================================

Every parameter but ``jaw`` moves vertices linearly; the jaw is a rotation, so the mesh is a
non-linear function of the articulation and the 7-PC model is an approximation of it (as with a
real speaker).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

PARAMS = ("jaw", "lip_open", "spread", "round", "tuck", "upper_raise", "puff", "corner_raise")
N_PARAMS = len(PARAMS)

# Jaw rotation axis (parallel to x) near the temporomandibular joints, head frame, mm.
JAW_PIVOT_YZ = np.array([-5.0, -85.0])
MOUTH = np.array([0.0, -42.0])  # (x, y) of the mouth centre, mm
LIP_HALF_WIDTH = 24.0  # mm, mouth centre to a corner

# The 17 poses of the model (the paper used 17 FaceGen poses): neutral, one per viseme shape,
# and extra shapes so the PCA spans lip rounding, smiling and cheek motion.
# Values are articulatory parameters in PARAMS order.
POSES: dict[str, tuple[float, ...]] = {
    "neutral": (0, 0, 0, 0, 0, 0, 0, 0),
    "a": (13, 6, 3, 0, 0, 1, 0, 0),
    "e": (8, 4, 6, 0, 0, 1, 0, 0.5),
    "i": (4, 2, 9, -1, 0, 1, 0, 1.5),
    "o": (9, 3, -4, 7, 0, 0, 0, 0),
    "u": (4, 1, -7, 11, 0, 0, 0, 0),
    "B": (2, -4, 1, 1, 0, 0, 0.5, 0),
    "F": (3, 0, 1, 0, 7, 2, 0, 0),
    "D": (4, 1, 3, 0, 0, 0.5, 0, 0),
    "CH": (3, 2, -3, 7, 0, 1.5, 0, 0),
    "J": (7, 2, 1, 1, 0, 0, 0, 0),
    "K": (6, 2, 2, 0, 0, 0, 0, 0),
    "N": (3, 1, 2, 0, 0, 0, 0, 0),
    "R": (5, 2, 2, 1, 0, 0.5, 0, 0),
    "L": (6, 3, 2, 0, 0, 0, 0, 0),
    "smile": (2, 1, 8, 0, 0, 1, 1, 5),
    "puff": (1, -3, 0, 2, 0, 0, 6, 0),
}

# Which pose gives each viseme's shape (the representative phoneme; /o/ for the o viseme).
VISEME_POSE = {
    "NEUTRAL": "neutral",
    "a": "a",
    "e": "e",
    "i": "i",
    "o": "o",
    "B": "B",
    "F": "F",
    "D": "D",
    "CH": "CH",
    "J": "J",
    "K": "K",
    "N": "N",
    "R": "R",
    "L": "L",
}

# Marker layout: name -> approximate (x, y) on the face, mm; snapped to the nearest vertex.
MARKER_SITES: dict[str, tuple[float, float]] = {
    "upper_lip_mid": (0, -36),
    "upper_lip_l": (12, -37),
    "upper_lip_r": (-12, -37),
    "lower_lip_mid": (0, -49),
    "lower_lip_l": (12, -48),
    "lower_lip_r": (-12, -48),
    "corner_l": (24, -42),
    "corner_r": (-24, -42),
    "philtrum": (0, -24),
    "nasolabial_l": (30, -26),
    "nasolabial_r": (-30, -26),
    "below_lip": (0, -60),
    "chin_mid": (0, -75),
    "chin_l": (18, -72),
    "chin_r": (-18, -72),
    "jaw_l": (45, -62),
    "jaw_r": (-45, -62),
    "jaw_low_l": (32, -80),
    "jaw_low_r": (-32, -80),
    "cheek_l": (42, -22),
    "cheek_r": (-42, -22),
    "cheek_low_l": (40, -42),
    "cheek_low_r": (-40, -42),
    "mentolabial_l": (12, -62),
    "mentolabial_r": (-12, -62),
}
# Markers on rigid parts of the head (forehead, nose bridge), head frame, mm. They are not
# part of the lower-face mesh and never move with articulation.
RIGID_MARKERS: dict[str, tuple[float, float, float]] = {
    "forehead_l": (30.0, 75.0, 38.0),
    "forehead_mid": (0.0, 80.0, 45.0),
    "forehead_r": (-30.0, 75.0, 38.0),
    "nose_bridge": (0.0, 38.0, 52.0),
}

GRID_COLS, GRID_ROWS = 25, 17  # 425 vertices


def _grid() -> tuple[np.ndarray, np.ndarray]:
    """Neutral vertices (n, 3) mm and triangles (m, 3) of the lower-face patch."""
    xs = np.linspace(-62.0, 62.0, GRID_COLS)
    ys = np.linspace(-92.0, -8.0, GRID_ROWS)
    gx, gy = np.meshgrid(xs, ys)
    # A rounded front: an ellipse across the face, receding towards the chin's underside.
    gz = 48.0 * np.sqrt(np.clip(1.0 - (gx / 80.0) ** 2, 0.0, None)) - 48.0
    gz -= 0.004 * np.clip(-60.0 - gy, 0.0, None) ** 2
    verts = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
    idx = np.arange(GRID_ROWS * GRID_COLS).reshape(GRID_ROWS, GRID_COLS)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return verts, tris


def _gauss(x: np.ndarray, y: np.ndarray, cx: float, cy: float, sx: float, sy: float):
    return np.exp(-0.5 * (((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))


def _fields(verts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear displacement fields (7, n, 3) per mm of each non-jaw parameter, and the jaw
    weight (n,) in [0, 1] (how fully each vertex follows the jaw)."""
    x, y = verts[:, 0], verts[:, 1]
    mx, my = MOUTH
    n = len(verts)
    f = np.zeros((N_PARAMS - 1, n, 3))
    upper = _gauss(x, y, mx, my + 7, 16, 7) * (y > my - 1)
    lower = _gauss(x, y, mx, my - 7, 16, 8) * (y <= my + 1)
    lips = _gauss(x, y, mx, my, 20, 10)
    side = np.sign(x - mx)
    corners = _gauss(np.abs(x - mx), y, LIP_HALF_WIDTH, my, 9, 7)
    # lip_open: upper lip up 40 %, lower lip down 60 % of the separation
    f[0, :, 1] = 0.4 * upper - 0.6 * lower
    # spread: corners and the lips' sides outwards, slight flattening
    f[1, :, 0] = side * (corners + 0.5 * lips * np.abs(x - mx) / LIP_HALF_WIDTH)
    f[1, :, 2] = -0.15 * lips
    # round: protrusion and narrowing
    f[2, :, 2] = lips
    f[2, :, 0] = -0.6 * side * (corners + 0.4 * lips * np.abs(x - mx) / LIP_HALF_WIDTH)
    # tuck: lower lip up and back
    f[3, :, 1] = lower
    f[3, :, 2] = -0.7 * lower
    # upper_raise
    f[4, :, 1] = upper
    f[4, :, 2] = 0.2 * upper
    # puff: cheeks out
    cheeks = _gauss(np.abs(x), y, 40, -45, 12, 16)
    f[5, :, 2] = cheeks
    f[5, :, 0] = 0.4 * np.sign(x) * cheeks
    # corner_raise
    f[6, :, 1] = corners + 0.3 * _gauss(np.abs(x), y, 32, -30, 10, 10)
    # Jaw weight: lower lip, chin and jaw follow fully; above the mouth nothing moves.
    jaw_w = 1.0 / (1.0 + np.exp((y - (my - 2.0)) / 3.0))
    jaw_w *= 1.0 - 0.35 * _gauss(np.abs(x), y, 60, -40, 10, 30)  # cheeks stretch, not rotate
    return f, jaw_w


@dataclass(frozen=True)
class AffineMap:
    """``out = const + p_lin @ lin + cos(θ)·(c0 + p_lin @ c1) + sin(θ)·(s0 + p_lin @ s1)``
    where ``p_lin`` are the 7 linear parameters and θ the jaw angle: the exact mesh (or any
    linear function of it) for an articulation, evaluated without building the mesh."""

    const: np.ndarray  # (d,)
    lin: np.ndarray  # (7, d)
    c0: np.ndarray
    c1: np.ndarray
    s0: np.ndarray
    s1: np.ndarray

    def __call__(self, params: np.ndarray) -> np.ndarray:
        """``params`` (..., 8) with jaw in degrees -> (..., d)."""
        params = np.asarray(params, dtype=float)
        theta = np.deg2rad(params[..., :1])
        p = params[..., 1:]
        return (
            self.const
            + p @ self.lin
            + np.cos(theta) * (self.c0 + p @ self.c1)
            + np.sin(theta) * (self.s0 + p @ self.s1)
        )

    def project(self, matrix: np.ndarray, offset: np.ndarray | None = None) -> AffineMap:
        """Compose with a linear map ``out' = (out - offset) @ matrix.T``."""
        off = 0.0 if offset is None else offset
        return AffineMap(
            (self.const - off) @ matrix.T,
            self.lin @ matrix.T,
            self.c0 @ matrix.T,
            self.c1 @ matrix.T,
            self.s0 @ matrix.T,
            self.s1 @ matrix.T,
        )


class ArticulatoryFace:
    """The parametric lower face: neutral mesh, displacement fields and jaw rotation."""

    def __init__(self):
        self.neutral, self.triangles = _grid()
        self.fields, self.jaw_weight = _fields(self.neutral)
        self.mesh_map = self._build_mesh_map()

    def _build_mesh_map(self) -> AffineMap:
        """Exact affine-in-(p, cos θ, sin θ) form of :meth:`deform`, flattened to (n*3,)."""
        n = len(self.neutral)
        w = self.jaw_weight
        py, pz = JAW_PIVOT_YZ
        base = self.neutral.copy()
        rel_y, rel_z = base[:, 1] - py, base[:, 2] - pz
        fy, fz = self.fields[:, :, 1], self.fields[:, :, 2]
        const = base.copy()
        # v' = v_lin + w [ (cos-1) (y - py) - sin (z - pz) ] in y, and
        #      v_lin + w [ sin (y - py) + (cos-1) (z - pz) ] in z
        const[:, 1] -= w * rel_y
        const[:, 2] -= w * rel_z
        lin = self.fields.copy()
        lin[:, :, 1] -= w * fy
        lin[:, :, 2] -= w * fz
        c0 = np.zeros((n, 3))
        c0[:, 1] = w * rel_y
        c0[:, 2] = w * rel_z
        c1 = np.zeros((N_PARAMS - 1, n, 3))
        c1[:, :, 1] = w * fy
        c1[:, :, 2] = w * fz
        s0 = np.zeros((n, 3))
        s0[:, 1] = -w * rel_z
        s0[:, 2] = w * rel_y
        s1 = np.zeros((N_PARAMS - 1, n, 3))
        s1[:, :, 1] = -w * fz
        s1[:, :, 2] = w * fy
        flat = lambda a: a.reshape(a.shape[0], -1) if a.ndim == 3 else a.ravel()  # noqa: E731
        return AffineMap(flat(const), flat(lin), flat(c0), flat(c1), flat(s0), flat(s1))

    def deform(self, params: np.ndarray) -> np.ndarray:
        """Mesh vertices for an articulation.

        Parameters
        ----------
        params : (..., 8) articulatory parameters in ``PARAMS`` order (jaw in degrees).

        Returns
        -------
        (..., n_vertices, 3) vertices, mm, head frame.
        """
        params = np.asarray(params, dtype=float)
        lin = self.neutral + np.tensordot(params[..., 1:], self.fields, axes=(-1, 0))
        theta = np.deg2rad(params[..., 0])[..., None]
        py, pz = JAW_PIVOT_YZ
        y, z = lin[..., 1] - py, lin[..., 2] - pz
        ry = np.cos(theta) * y - np.sin(theta) * z + py
        rz = np.sin(theta) * y + np.cos(theta) * z + pz
        w = self.jaw_weight
        out = lin.copy()
        out[..., 1] = lin[..., 1] + w * (ry - lin[..., 1])
        out[..., 2] = lin[..., 2] + w * (rz - lin[..., 2])
        return out

    def marker_vertices(self) -> np.ndarray:
        """Vertex index of each mesh marker in ``MARKER_SITES`` order."""
        sites = np.array(list(MARKER_SITES.values()))
        d = np.linalg.norm(self.neutral[None, :, :2] - sites[:, None, :], axis=2)
        return np.argmin(d, axis=1)


@lru_cache(maxsize=1)
def articulatory_face() -> ArticulatoryFace:
    return ArticulatoryFace()

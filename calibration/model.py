"""The camera model: pinhole cameras with the full OpenCV distortion model or OpenCV's fisheye
model (``cv2.fisheye``), and a stereo rig.

Conventions (see docs/camera-model.md):

* ``rotation`` (Rodrigues vector) and ``translation`` map **world to camera**:
  ``X_cam = R @ X_world + t``, the convention of ``cv2.projectPoints`` and of Anipose.
* Lengths are **millimetres** (translation, 3D points); image coordinates are **pixels** with
  (0, 0) at the centre of the top-left pixel, as OpenCV uses them.
* ``size`` is ``(width, height)`` in pixels.
* ``distortions`` is the OpenCV vector ``(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4
  [, tau_x, tau_y]]]])`` of 4, 5, 8, 12 or 14 elements; for a fisheye camera
  (``fisheye = True``) the four ``cv2.fisheye`` coefficients ``(k1, k2, k3, k4)`` of
  ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``.

Files use the Anipose TOML layout (``[cam_0]``, ``[cam_1]`` … with ``name``, ``size``,
``matrix``, ``distortions``, ``rotation``, ``translation``, and ``fisheye = true`` for a
fisheye camera) plus our own keys: the error figures stay inside ``[cam_N]`` (Anipose ignores
them) and everything else goes under ``[metadata]`` (Anipose skips that table), so
Anipose-family tools can read our files and we can read theirs. A ``[cam_N]`` key that is
neither is refused rather than ignored: a camera read without a key that changes its
geometry (as ``fisheye`` does) would be silently wrong.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from visemecap.atomic import atomic_open
from visemecap.calibration.geometry_checks import EXPECTED, rig_problems
from visemecap.errors import ConfigError, InputError

#: Lengths of distortion vector OpenCV accepts.
DISTORTION_LENGTHS = (4, 5, 8, 12, 14)
#: Names of the distortion coefficients, in OpenCV order.
DISTORTION_NAMES = (
    "k1",
    "k2",
    "p1",
    "p2",
    "k3",
    "k4",
    "k5",
    "k6",
    "s1",
    "s2",
    "s3",
    "s4",
    "tau_x",
    "tau_y",
)
#: Keys of a ``[cam_N]`` table that the Anipose layout defines.
ANIPOSE_KEYS = ("name", "size", "matrix", "distortions", "rotation", "translation", "fisheye")
#: Our own per-camera keys (numbers, px), kept in ``PinholeCamera.extra``.
EXTRA_KEYS = ("rms_reprojection_error_px", "intrinsic_rms_reprojection_error_px")
#: Number of distortion coefficients of the fisheye model.
FISHEYE_DISTORTIONS = 4
FORMAT_NAME = "visemecap-camera-model"
FORMAT_VERSION = 1

# Iterate undistortion to convergence: OpenCV's default is a fixed 5 iterations, which leaves
# visible errors towards the corners of strongly distorted images.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


@dataclass
class PinholeCamera:
    """One calibrated camera.

    Parameters
    ----------
    name : str
        Camera name, as in the rig config (e.g. ``"left"``).
    size : (int, int)
        Image ``(width, height)`` in pixels.
    matrix : (3, 3) array
        Intrinsic matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` in pixels.
    distortions : (4|5|8|12|14,) array
        OpenCV distortion coefficients (dimensionless).
    rotation : (3,) array
        Rodrigues vector of the world->camera rotation (radians).
    translation : (3,) array
        World->camera translation in millimetres.
    extra : dict
        Additional per-camera keys stored in the ``[cam_N]`` table, from
        :data:`EXTRA_KEYS` (e.g. ``rms_reprojection_error_px``).
    fisheye : bool
        OpenCV's fisheye model (``cv2.fisheye``, equidistant projection with four
        coefficients) instead of the pinhole distortion model.
    """

    name: str
    size: tuple[int, int]
    matrix: np.ndarray
    distortions: np.ndarray = field(default_factory=lambda: np.zeros(5))
    rotation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    extra: dict[str, Any] = field(default_factory=dict)
    fisheye: bool = False

    def __post_init__(self) -> None:
        self.size = (int(self.size[0]), int(self.size[1]))
        self.matrix = np.asarray(self.matrix, dtype=np.float64).reshape(3, 3)
        self.distortions = np.asarray(self.distortions, dtype=np.float64).ravel()
        self.fisheye = bool(self.fisheye)
        if self.fisheye and self.distortions.size != FISHEYE_DISTORTIONS:
            raise ValueError(
                f"camera {self.name!r}: a fisheye camera has {FISHEYE_DISTORTIONS} distortion "
                f"coefficients (k1..k4), got {self.distortions.size}"
            )
        if self.distortions.size not in DISTORTION_LENGTHS:
            raise ValueError(
                f"camera {self.name!r}: distortions must have one of "
                f"{DISTORTION_LENGTHS} elements, got {self.distortions.size}"
            )
        self.rotation = np.asarray(self.rotation, dtype=np.float64).reshape(3)
        self.translation = np.asarray(self.translation, dtype=np.float64).reshape(3)

    # --- geometry -------------------------------------------------------------------------
    @property
    def rotation_matrix(self) -> np.ndarray:
        """(3, 3) world->camera rotation matrix."""
        return cv2.Rodrigues(self.rotation)[0]

    @property
    def center_mm(self) -> np.ndarray:
        """(3,) optical centre in world coordinates, mm."""
        return -self.rotation_matrix.T @ self.translation

    @property
    def extrinsic(self) -> np.ndarray:
        """(4, 4) homogeneous world->camera transform (translation in mm)."""
        T = np.eye(4)
        T[:3, :3] = self.rotation_matrix
        T[:3, 3] = self.translation
        return T

    @property
    def model(self) -> str:
        """``"fisheye"`` or ``"pinhole"``."""
        return "fisheye" if self.fisheye else "pinhole"

    @property
    def projection_matrix(self) -> np.ndarray:
        """(3, 4) ``K [R | t]`` for undistorted pixel coordinates (mm in, px out)."""
        return self.matrix @ self.extrinsic[:3]

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points ``(..., 3)`` mm -> camera-frame points ``(..., 3)`` mm."""
        p = np.asarray(points, dtype=np.float64)
        return p @ self.rotation_matrix.T + self.translation

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project world points to distorted pixel coordinates.

        Parameters
        ----------
        points : (..., 3) array
            World points in mm.

        Returns
        -------
        (..., 2) array
            Pixel coordinates. Points at or behind the camera's image plane (z <= 0 in the
            camera frame) are NaN, since they have no image.
        """
        p = np.asarray(points, dtype=np.float64)
        shape = p.shape[:-1]
        flat = p.reshape(-1, 3)
        if flat.shape[0] == 0:
            return np.zeros(shape + (2,))
        project = cv2.fisheye.projectPoints if self.fisheye else cv2.projectPoints
        px, _ = project(
            flat.reshape(-1, 1, 3), self.rotation, self.translation, self.matrix, self.distortions
        )
        px = px.reshape(-1, 2)
        behind = self.to_camera(flat)[:, 2] <= 0
        px[behind] = np.nan
        return px.reshape(shape + (2,))

    def undistort_points(self, px: np.ndarray, pixels: bool = False) -> np.ndarray:
        """Remove lens distortion from pixel coordinates.

        Parameters
        ----------
        px : (..., 2) array
            Distorted pixel coordinates. NaN rows stay NaN.
        pixels : bool
            False (default): return normalised image coordinates ``(x/z, y/z)``
            (dimensionless). True: return undistorted pixel coordinates through ``matrix``.

        Returns
        -------
        (..., 2) array
        """
        q = np.asarray(px, dtype=np.float64)
        shape = q.shape[:-1]
        flat = q.reshape(-1, 2)
        out = np.full_like(flat, np.nan)
        ok = np.isfinite(flat).all(axis=1)
        if ok.any():
            P = self.matrix if pixels else None
            undistort = cv2.fisheye.undistortPoints if self.fisheye else cv2.undistortPoints
            und = undistort(
                flat[ok].reshape(-1, 1, 2),
                self.matrix,
                self.distortions,
                R=None,
                P=P,
                criteria=_UNDISTORT_CRITERIA,
            )
            out[ok] = und.reshape(-1, 2)
        return out.reshape(shape + (2,))

    def in_image(self, px: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean ``(...,)``: pixel coordinates inside the image (by ``margin`` px)."""
        q = np.asarray(px, dtype=np.float64)
        w, h = self.size
        with np.errstate(invalid="ignore"):
            return (
                (q[..., 0] >= -0.5 + margin)
                & (q[..., 0] <= w - 0.5 - margin)
                & (q[..., 1] >= -0.5 + margin)
                & (q[..., 1] <= h - 0.5 - margin)
            )

    # --- serialisation --------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The ``[cam_N]`` table: Anipose keys first, then ``extra``."""
        d: dict[str, Any] = {
            "name": self.name,
            "size": [int(self.size[0]), int(self.size[1])],
            "matrix": self.matrix.tolist(),
            "distortions": self.distortions.tolist(),
            "rotation": self.rotation.tolist(),
            "translation": self.translation.tolist(),
        }
        if self.fisheye:  # Anipose writes the key for fisheye cameras only
            d["fisheye"] = True
        for k, v in self.extra.items():
            if k in d:
                raise ValueError(f"camera {self.name!r}: extra key {k!r} clashes with a model key")
            d[k] = v
        return d

    @classmethod
    def from_dict(
        cls, d: dict[str, Any], path: str | Path = "<dict>", table: str = "cam"
    ) -> PinholeCamera:
        """Build a camera from a ``[cam_N]`` table; ConfigError naming the key when malformed
        or not one this project reads (:data:`ANIPOSE_KEYS`, :data:`EXTRA_KEYS`)."""
        unknown = sorted(k for k in d if k not in ANIPOSE_KEYS and k not in EXTRA_KEYS)
        if unknown:
            raise ConfigError(
                path,
                f"{table}.{unknown[0]}",
                f"only the keys {', '.join(ANIPOSE_KEYS + EXTRA_KEYS)}",
                problem="unknown key (refused rather than ignored, since it may change the "
                "camera's geometry)",
            )
        fisheye = d.get("fisheye", False)
        if not isinstance(fisheye, bool):
            raise ConfigError(path, f"{table}.fisheye", "true or false", fisheye)

        def arr(key, shape, default=None):
            if key not in d:
                if default is not None:
                    return default
                raise ConfigError(path, f"{table}.{key}", f"an array of shape {shape}")
            try:
                a = np.asarray(d[key], dtype=np.float64)
            except (TypeError, ValueError):
                raise ConfigError(
                    path, f"{table}.{key}", f"numbers, shape {shape}", d[key]
                ) from None
            if shape is not None and a.shape != shape:
                raise ConfigError(path, f"{table}.{key}", f"shape {shape}", list(a.shape))
            if not np.isfinite(a).all():
                raise ConfigError(path, f"{table}.{key}", "finite numbers", d[key])
            return a

        if not isinstance(d.get("name"), str):
            raise ConfigError(path, f"{table}.name", "a string", d.get("name"))
        size = arr("size", (2,))
        if (size <= 0).any() or (size != np.round(size)).any():
            raise ConfigError(path, f"{table}.size", "[width, height] positive integers", d["size"])
        matrix = arr("matrix", (3, 3))
        dist = arr("distortions", None)
        if fisheye and (dist.ndim != 1 or dist.size != FISHEYE_DISTORTIONS):
            raise ConfigError(
                path,
                f"{table}.distortions",
                f"{FISHEYE_DISTORTIONS} numbers k1..k4 for a fisheye camera (fisheye = true)",
                d["distortions"],
            )
        if dist.ndim != 1 or dist.size not in DISTORTION_LENGTHS:
            raise ConfigError(
                path,
                f"{table}.distortions",
                f"a list of {', '.join(map(str, DISTORTION_LENGTHS))} numbers",
                d["distortions"],
            )
        rotation = arr("rotation", (3,), default=np.zeros(3))
        translation = arr("translation", (3,), default=np.zeros(3))
        extra = {}
        for k in EXTRA_KEYS:
            if k in d:
                v = d[k]
                if isinstance(v, bool) or not isinstance(v, (int, float, str)):
                    raise ConfigError(path, f"{table}.{k}", "a number (px)", v)
                extra[k] = v
        return cls(
            d["name"],
            (int(size[0]), int(size[1])),
            matrix,
            dist,
            rotation,
            translation,
            extra,
            fisheye,
        )


@dataclass
class StereoRig:
    """A set of calibrated cameras sharing one world frame (usually the first camera's).

    Parameters
    ----------
    cameras : list of PinholeCamera
        In file order (``cam_0``, ``cam_1``, …).
    metadata : dict
        The ``[metadata]`` table: calibration provenance and quality. Keys written by
        ``toolkit calibrate`` are documented in docs/camera-model.md (``units``,
        ``rms_reprojection_error_px``, ``board``, ``date``, ``views`` …).
    """

    cameras: list[PinholeCamera]
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def camera(self, name: str) -> PinholeCamera:
        """The camera called ``name`` (KeyError listing the names otherwise)."""
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(f"no camera {name!r} in rig (cameras: {', '.join(self.names)})")

    def __getitem__(self, key: int | str) -> PinholeCamera:
        return self.camera(key) if isinstance(key, str) else self.cameras[key]

    def __len__(self) -> int:
        return len(self.cameras)

    def relative_pose(self, i: int | str = 0, j: int | str = 1) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3), t (3,) mm) mapping camera ``i``'s frame to camera ``j``'s frame."""
        Ti, Tj = self[i].extrinsic, self[j].extrinsic
        T = Tj @ np.linalg.inv(Ti)
        return T[:3, :3], T[:3, 3]

    def baseline_mm(self, i: int | str = 0, j: int | str = 1) -> float:
        """Distance between the optical centres of cameras ``i`` and ``j``, mm."""
        return float(np.linalg.norm(self[i].center_mm - self[j].center_mm))


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix (3, 3) in degrees (numerically safe near 0 and 180)."""
    c = (np.trace(R) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(c, -1.0, 1.0))))


def _plain(value: Any) -> Any:
    """Convert NumPy scalars/arrays inside metadata to TOML-serialisable Python types."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)  # TOML has nan/inf but many readers choke on them
    return value


def save_camera_model(rig: StereoRig, path: str | Path) -> Path:
    """Write ``rig`` to ``path`` in the Anipose TOML layout plus our ``[metadata]``.

    The file is written to a temporary name and renamed, so an existing calibration is never
    left half-written.
    """
    path = Path(path)
    doc: dict[str, Any] = {}
    for i, cam in enumerate(rig.cameras):
        doc[f"cam_{i}"] = _plain(cam.to_dict())
    meta = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "units": "mm"}
    meta.update(rig.metadata)
    doc["metadata"] = _plain(meta)
    text = dumps_toml(doc)
    tomllib.loads(text)  # never write a file we could not read back
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return path


def dumps_toml(doc: dict[str, Any]) -> str:
    """TOML text with inline arrays (matrices on one line, long grids one row per line), the
    way Anipose-family files look; ``tomli_w`` would put every number on its own line."""
    out: list[str] = []
    _toml_table(doc, [], out)
    return "\n".join(out).lstrip("\n") + "\n"


def _toml_table(d: dict, path: list[str], out: list[str]) -> None:
    scalars = {k: v for k, v in d.items() if not isinstance(v, dict) and not _is_table_array(v)}
    if path and (scalars or not d):
        out.append("")
        out.append(f"[{'.'.join(_toml_key(p) for p in path)}]")
    for k, v in scalars.items():
        out.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in d.items():
        if isinstance(v, dict):
            _toml_table(v, path + [k], out)
        elif _is_table_array(v):
            for item in v:
                out.append("")
                out.append(f"[[{'.'.join(_toml_key(p) for p in path + [k])}]]")
                for kk, vv in item.items():
                    out.append(f"{_toml_key(kk)} = {_toml_value(vv)}")


def _is_table_array(v) -> bool:
    return isinstance(v, list) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def _toml_key(k: str) -> str:
    import re

    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _toml_value(k)


def _toml_value(v) -> str:
    import json

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return (
            repr(v)
            if math.isfinite(v)
            else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
        )
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple)):
        items = [_toml_value(x) for x in v]
        if len(v) > 4 and all(isinstance(x, (list, tuple)) for x in v):  # a grid: one row per line
            return "[\n" + "".join(f"    {i},\n" for i in items) + "]"
        return "[" + ", ".join(items) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def load_camera_model(path: str | Path) -> StereoRig:
    """Read a camera-model TOML (ours or any Anipose-layout file).

    Raises
    ------
    InputError
        The file is missing or is not TOML.
    ConfigError
        A ``[cam_N]`` table is malformed (names the key and what was expected), there are no
        cameras, or they are no usable rig (:mod:`geometry_checks`: a singular matrix, a
        distortion no lens has, two cameras in one place).
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise InputError(
            f"{path}: camera-model file not found (run `toolkit calibrate` to make one)"
        ) from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, expected a camera-model TOML file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a valid TOML camera-model file ({exc})") from None
    meta = doc.get("metadata", {})
    if not isinstance(meta, dict):
        raise ConfigError(path, "metadata", "a table", meta)
    # Anipose's reader takes every top-level table but metadata as a camera, sorted by key.
    keys = sorted(
        (k for k in doc if k != "metadata"),
        key=lambda k: (int(k[4:]) if k.startswith("cam_") and k[4:].isdigit() else 10**9, k),
    )
    cameras = []
    for k in keys:
        if not isinstance(doc[k], dict):
            raise ConfigError(path, k, "a camera table ([cam_N])", doc[k])
        cameras.append(PinholeCamera.from_dict(doc[k], path, k))
    if not cameras:
        raise ConfigError(path, "cam_0", "at least one [cam_N] camera table")
    if int(meta.get("format_version", FORMAT_VERSION)) > FORMAT_VERSION:
        raise InputError(
            f"{path}: camera-model format_version {meta['format_version']} is newer than "
            f"this software reads ({FORMAT_VERSION}); upgrade visemecap"
        )
    rig = StereoRig(cameras, dict(meta))
    problems = rig_problems(rig)
    if problems:
        i, key, problem = problems[0]
        raise ConfigError(
            path, f"{keys[i]}.{key}", EXPECTED[key], problem=f"camera {cameras[i].name}: {problem}"
        )
    return rig

"""A camera's marker layout: names and reference positions of its markers, the LED, thresholds.

``rig layout`` makes one per camera from a reference frame; ``rig record`` tracks with it
(``[[cameras]] layout = PATH`` or ``rig record --layout DIR``). On disk it is
``<camera>.layout.toml`` (format in ``docs/cameras.md``) beside ``<camera>.reference.png``,
the reference frame itself, so names can be corrected later without grabbing a new frame.

Two ways to name the markers of a reference frame:

- ``face``: the face model's marker layout, matched by :func:`rig.tracking.layout.label_reference`
  (template = the model's neutral markers projected through a calibrated camera, or seen
  frontally when there is no calibration);
- ``generic``: any set of markers, named ``m01, m02, ...`` in reading order (rows top to bottom,
  left to right within a row).

Dark markers on a bright background (``polarity = "dark"``) are tracked on the inverted image.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from visemecap.errors import ConfigError, InputError
from visemecap.rig.tracking.detect import DetectParams

FORMAT = 1
POLARITIES = ("bright", "dark")
_DETECT_KEYS = ("k_sigma", "min_contrast", "min_area", "max_area", "min_inertia")


@dataclass
class MarkerLayout:
    """One camera's labelled reference frame.

    Attributes
    ----------
    camera : str
        Camera name in the rig config.
    width, height : int
        Image size in px the layout was made at.
    template : str
        ``"face"`` or ``"generic"``: how the names were given.
    names : list of str
        Marker names, in the order the session stores them.
    xy : (n_markers, 2) float64
        Reference positions in px (pixel centres on integers).
    led_roi : (x, y, w, h) or None
        The metronome LED's rectangle (excluded from marker search), None = no LED in view.
    polarity : str
        ``"bright"`` markers on a dark background or ``"dark"`` ones on a bright background.
    detect : DetectParams
        Detection settings (``threshold`` None = automatic per frame).
    reference_threshold : float
        The threshold the reference frame was detected with (grey levels, for the record).
    source : str
        URI the reference frame came from.
    reference_frame : int
        Its frame number in that source.
    """

    camera: str
    width: int
    height: int
    template: str
    names: list[str]
    xy: np.ndarray
    led_roi: tuple[int, int, int, int] | None = None
    polarity: str = "bright"
    detect: DetectParams = field(default_factory=DetectParams)
    reference_threshold: float = float("nan")
    source: str = ""
    reference_frame: int = 0

    def __post_init__(self):
        self.xy = np.asarray(self.xy, dtype=np.float64).reshape(-1, 2)
        self.names = list(self.names)
        if len(self.names) != len(self.xy):
            raise InputError(
                f"layout of {self.camera}: {len(self.names)} names for {len(self.xy)} markers"
            )
        if len(set(self.names)) != len(self.names):
            dup = sorted({n for n in self.names if self.names.count(n) > 1})
            raise InputError(f"layout of {self.camera}: marker names repeat: {', '.join(dup)}")
        if self.polarity not in POLARITIES:
            raise InputError(
                f"layout of {self.camera}: polarity must be one of {POLARITIES}, "
                f"got {self.polarity!r}"
            )

    def tracking_config(self, **kw):
        """A :class:`~rig.tracking.pipeline.TrackingConfig` that tracks these markers."""
        from visemecap.rig.tracking.pipeline import TrackingConfig

        return TrackingConfig(
            self.xy.copy(),
            list(self.names),
            led_roi=self.led_roi,
            detect=replace(self.detect, exclude=list(self.detect.exclude)),
            polarity=self.polarity,
            anchored=True,
            **kw,
        )

    def renamed(self, renames: dict[str, str]) -> MarkerLayout:
        """The layout with markers renamed (``{old: new}``); an unknown old name is an error."""
        unknown = [old for old in renames if old not in self.names]
        if unknown:
            raise InputError(
                f"layout of {self.camera}: no marker named {', '.join(unknown)} to rename "
                f"(markers: {', '.join(self.names)})"
            )
        return replace(self, names=[renames.get(n, n) for n in self.names], xy=self.xy.copy())

    def swapped(self, a: str, b: str) -> MarkerLayout:
        """The layout with the positions of markers ``a`` and ``b`` exchanged (a label that
        went to the wrong dot)."""
        missing = [n for n in (a, b) if n not in self.names]
        if missing:
            raise InputError(
                f"layout of {self.camera}: no marker named {', '.join(missing)} to swap "
                f"(markers: {', '.join(self.names)})"
            )
        xy = self.xy.copy()
        i, j = self.names.index(a), self.names.index(b)
        xy[[i, j]] = xy[[j, i]]
        return replace(self, names=list(self.names), xy=xy)

    def prepare_image(self, image: np.ndarray) -> np.ndarray:
        """The image markers are detected in: as is for bright markers, inverted for dark."""
        return image if self.polarity == "bright" else cv2.bitwise_not(image)


def layout_paths(directory: str | Path, camera: str) -> tuple[Path, Path, Path]:
    """``(layout.toml, layout.png, reference.png)`` of ``camera`` in ``directory``."""
    d = Path(directory)
    return (
        d / f"{camera}.layout.toml",
        d / f"{camera}.layout.png",
        d / f"{camera}.reference.png",
    )


# --- naming ---------------------------------------------------------------------------------


def reading_order(xy) -> np.ndarray:
    """Indices of ``(n, 2)`` points in reading order: rows top to bottom, left to right.

    Points join a row while they are within half the median nearest-neighbour spacing of the
    row's first point in y, so a slightly tilted row stays one row; the order does not depend
    on the order the points came in.
    """
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 2:
        return np.arange(len(pts))
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    np.fill_diagonal(d, np.inf)
    tol = 0.5 * float(np.median(d.min(axis=1)))
    by_y = np.lexsort((pts[:, 0], pts[:, 1]))
    rows, current, row_y = [], [by_y[0]], pts[by_y[0], 1]
    for i in by_y[1:]:
        if pts[i, 1] - row_y > tol:
            rows.append(current)
            current, row_y = [i], pts[i, 1]
        else:
            current.append(i)
    rows.append(current)
    return np.concatenate([np.array(r)[np.argsort(pts[r, 0], kind="stable")] for r in rows])


def generic_names(n: int) -> list[str]:
    """``m01, m02, ...`` (three digits from 100 markers on)."""
    width = max(2, len(str(n)))
    return [f"m{i + 1:0{width}d}" for i in range(n)]


def face_template_2d(layout_world) -> np.ndarray:
    """The face model's neutral markers ``(n, 3)`` mm (x right, y up, z towards the camera) as
    a frontal camera sees them: ``(x, -y)`` (image y points down). Scale and position are
    found by the matcher's affine fit."""
    pts = np.asarray(layout_world, dtype=np.float64)
    return np.stack([pts[:, 0], -pts[:, 1]], axis=1)


# --- files ----------------------------------------------------------------------------------


def save_layout(layout: MarkerLayout, path: str | Path) -> None:
    """Write ``layout`` as TOML (atomically: a crash leaves the old file or the new one)."""
    import os

    import tomli_w

    det = layout.detect
    doc = {
        "layout": {
            "format": FORMAT,
            "camera": layout.camera,
            "template": layout.template,
            "width": int(layout.width),
            "height": int(layout.height),
            "polarity": layout.polarity,
            "source": layout.source,
            "reference_frame": int(layout.reference_frame),
        },
        "detect": {
            "threshold": "auto" if det.threshold is None else int(det.threshold),
            **{k: getattr(det, k) for k in _DETECT_KEYS},
            "reference_threshold": round(float(layout.reference_threshold), 3),
        },
        "markers": [
            {"name": n, "x": round(float(x), 4), "y": round(float(y), 4)}
            for n, (x, y) in zip(layout.names, layout.xy)
        ],
    }
    if layout.led_roi is not None:
        doc["led"] = {"roi": [int(v) for v in layout.led_roi]}
    if det.exclude:
        doc["detect"]["exclude"] = [[int(v) for v in r] for r in det.exclude]
    head = (
        f"# Marker layout of camera {layout.camera!r}, written by `rig layout`.\n"
        "# Positions in px (pixel centres on integers). Fix a wrong name with\n"
        "# `rig layout --edit --out DIR --rename OLD=NEW` or `--swap A,B`, not by hand.\n"
    )
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(head + tomli_w.dumps(doc), encoding="utf-8")
    os.replace(tmp, path)


def load_layout(path: str | Path) -> MarkerLayout:
    """Read a ``<camera>.layout.toml``.

    Raises
    ------
    InputError
        The file is missing.
    ConfigError
        A key is missing or malformed (the message names file and key).
    """
    import tomllib

    path = Path(path)
    if not path.is_file():
        raise InputError(
            f"marker layout {path}: no such file; make it with `rig layout --out {path.parent}`"
        )
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "(file)", "valid TOML", str(exc)) from None

    def need(table: dict, key: str, kind, where: str, expected: str):
        v = table.get(key)
        if not isinstance(v, kind) or isinstance(v, bool) and kind is not bool:
            raise ConfigError(path, f"{where}{key}", expected, v if key in table else "missing")
        return v

    lay = need(doc, "layout", dict, "", "a [layout] table")
    if lay.get("format") != FORMAT:
        raise ConfigError(path, "layout.format", f"{FORMAT}", lay.get("format", "missing"))
    det_t = doc.get("detect", {})
    thr = det_t.get("threshold", "auto")
    if thr != "auto" and not (isinstance(thr, int) and 0 <= thr <= 255):
        raise ConfigError(path, "detect.threshold", '"auto" or 0..255', thr)
    detect = DetectParams(
        threshold=None if thr == "auto" else int(thr),
        **{k: det_t[k] for k in _DETECT_KEYS if k in det_t},
        exclude=[tuple(int(v) for v in r) for r in det_t.get("exclude", [])],
    )
    markers = need(doc, "markers", list, "", "an array of [[markers]]")
    if not markers:
        raise ConfigError(path, "markers", "at least one marker", "none")
    names, xy = [], []
    for i, m in enumerate(markers):
        names.append(need(m, "name", str, f"markers[{i}].", "a name"))
        xy.append([need(m, k, (int, float), f"markers[{i}].", "a number (px)") for k in ("x", "y")])
    led = doc.get("led", {}).get("roi")
    if led is not None and not (isinstance(led, list) and len(led) == 4):
        raise ConfigError(path, "led.roi", "[x, y, w, h]", led)
    return MarkerLayout(
        camera=need(lay, "camera", str, "layout.", "a camera name"),
        width=need(lay, "width", int, "layout.", "px"),
        height=need(lay, "height", int, "layout.", "px"),
        template=lay.get("template", "generic"),
        names=names,
        xy=np.array(xy, dtype=np.float64),
        led_roi=tuple(int(v) for v in led) if led is not None else None,
        polarity=lay.get("polarity", "bright"),
        detect=detect,
        reference_threshold=float(det_t.get("reference_threshold", float("nan"))),
        source=lay.get("source", ""),
        reference_frame=int(lay.get("reference_frame", 0)),
    )


def draw_layout(image: np.ndarray, layout: MarkerLayout) -> np.ndarray:
    """The reference frame ``(h, w)`` uint8 as BGR with every marker ringed and named and the
    LED rectangle drawn, for the operator to check the labels. Small frames are enlarged
    (nearest neighbour, up to 4x, to about 1600 px wide) so close names stay readable."""
    k = int(np.clip(1600 // max(image.shape[1], 1), 1, 4))
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if k > 1:
        out = cv2.resize(out, None, fx=k, fy=k, interpolation=cv2.INTER_NEAREST)
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.4

    def px(x, y):  # pixel centres on integers: centre of the enlarged pixel
        return int(round((x + 0.5) * k - 0.5)), int(round((y + 0.5) * k - 0.5))

    for name, (x, y) in zip(layout.names, layout.xy):
        if not np.isfinite([x, y]).all():
            continue
        c = px(x, y)
        cv2.circle(out, c, 3 + 2 * k, (0, 0, 255), 1, cv2.LINE_AA)
        cv2.putText(
            out, name, (c[0] + 4 + 2 * k, c[1] - 3), font, scale, (0, 255, 255), 1, cv2.LINE_AA
        )
    if layout.led_roi is not None:
        x, y, w, h = layout.led_roi
        cv2.rectangle(out, (x * k, y * k), ((x + w) * k - 1, (y + h) * k - 1), (0, 255, 0), 1)
        cv2.putText(out, "LED", (x * k, max(y * k - 4, 10)), font, scale, (0, 255, 0), 1)
    return out

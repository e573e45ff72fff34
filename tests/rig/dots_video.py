"""Test footage: videos of bright Gaussian dots at known sub-pixel centres, written by OpenCV.

The tracker never sees how these are made: it gets a video file, as from a real camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class DotsTruth:
    """Where the dots were drawn.

    Attributes
    ----------
    xy : (n_frames, n_dots, 2) float64
        Dot centres in px (pixel centres on integers), NaN where a dot was hidden or outside.
    names : list of str
        The names ``rig layout --template generic`` must give the dots (reading order of the
        grid the dots start on).
    """

    xy: np.ndarray
    names: list[str]


def grid_motion(
    n_frames: int,
    fps: float,
    rows: int,
    cols: int,
    origin=(60.0, 50.0),
    spacing=(45.0, 40.0),
    amplitude_px: float = 3.0,
    seed: int = 0,
) -> np.ndarray:
    """``(n_frames, rows*cols, 2)`` centres: a grid (row-major, so reading order) with every
    dot moving on its own slow ellipse of ``amplitude_px`` and a random sub-pixel offset."""
    rng = np.random.default_rng(seed)
    gy, gx = np.mgrid[0:rows, 0:cols]
    base = np.stack([origin[0] + spacing[0] * gx, origin[1] + spacing[1] * gy], -1).reshape(-1, 2)
    base = base + rng.uniform(-0.5, 0.5, base.shape)
    t = np.arange(n_frames)[:, None] / fps
    f = rng.uniform(0.5, 2.0, len(base))
    ph = rng.uniform(0, 2 * np.pi, len(base))
    dx = amplitude_px * np.sin(2 * np.pi * f * t + ph)
    dy = 0.6 * amplitude_px * np.cos(2 * np.pi * f * t + ph)
    return base[None] + np.stack([dx, dy], -1)


def render_dots(
    xy: np.ndarray,
    width: int,
    height: int,
    *,
    sigma_px: float = 1.6,
    peak: float = 200.0,
    background: float = 20.0,
    noise_sigma: float = 0.0,
    blur_sigma_px: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """One ``(height, width)`` uint8 frame with a Gaussian dot at each finite ``xy`` row.

    The dot is the Gaussian's integral over each pixel (what a sensor collects), so its
    intensity-weighted centroid is the drawn centre; ``blur_sigma_px`` adds a defocus
    blur, ``noise_sigma`` Gaussian sensor noise (grey levels)."""
    img = np.full((height, width), background, np.float64)
    r = int(np.ceil(4 * sigma_px)) + 2
    from scipy.special import erf

    for x, y in xy:
        if not np.isfinite([x, y]).all():
            continue
        x0, y0 = int(np.floor(x)) - r, int(np.floor(y)) - r
        ex = np.arange(x0, x0 + 2 * r + 2) - 0.5  # pixel edges
        ey = np.arange(y0, y0 + 2 * r + 2) - 0.5
        s = np.sqrt(2) * sigma_px
        px = np.diff(0.5 * erf((ex - x) / s))
        py = np.diff(0.5 * erf((ey - y) / s))
        patch = peak * 2 * np.pi * sigma_px**2 * np.outer(py, px)
        ys, xs = (
            slice(max(y0, 0), min(y0 + 2 * r + 1, height)),
            slice(max(x0, 0), min(x0 + 2 * r + 1, width)),
        )
        img[ys, xs] += patch[ys.start - y0 : ys.stop - y0, xs.start - x0 : xs.stop - x0]
    if blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma_px)
    if noise_sigma > 0:
        img = img + np.random.default_rng(seed).normal(0, noise_sigma, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def write_video(path, frames, fps: float, codec: str = "FFV1", quality: int | None = None):
    """Write ``frames`` (iterable of (h, w) uint8) with OpenCV: ``FFV1`` (lossless, .mkv) or
    ``MJPG`` (lossy JPEG at ``quality`` 0-100, OpenCV's own encoder, .avi). Returns ``path``."""
    frames = list(frames)
    h, w = frames[0].shape
    if codec == "MJPG":
        # OpenCV's own encoder; its grey mode writes JPEGs FFmpeg decodes wrongly, so the
        # frames go in as BGR (the replay converts back to grey)
        writer = cv2.VideoWriter(
            str(path), cv2.CAP_OPENCV_MJPEG, cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h), True
        )
        if quality is not None:
            writer.set(cv2.VIDEOWRITER_PROP_QUALITY, quality)
        frames = [cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in frames]
    else:
        writer = cv2.VideoWriter(
            str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*codec), fps, (w, h), False
        )
    assert writer.isOpened(), f"OpenCV cannot write {codec} to {path}"
    for f in frames:
        writer.write(f)
    writer.release()
    return path
